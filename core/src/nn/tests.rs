//! Crafted and corrupted model files: each is refused with the error that names its problem, or
//! runs on both engines with the same result, and never panics. Run these in a debug build
//! (`cargo test -p trajguide-core`): overflow checks are on there, so an `i32` accumulator or a
//! size product that overflowed would panic instead of passing silently.
//!
//! Sizes are computed in `u32` on every target ([`format`]), so the files whose size products
//! overflow a 32-bit `usize` are refused here, on a 64-bit host, exactly as on a microcontroller.

use proptest::prelude::*;

use super::format::{
    self, Header, LayerSpec, MAX_DIM, PreprocessSettings, QuantSpec, max_int8_bias,
};
use super::{Activation, LayerKind, Model, NnError, fast, int8, naive};
use crate::preprocess::Grid;

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

const MLP_I8: &[u8] = include_bytes!("../../../assets/models/mlp_i8.tgm");
const CNN_I8: &[u8] = include_bytes!("../../../assets/models/cnn_i8.tgm");

/// Rewrites the declared length and the CRC, so that only the structural checks can refuse the
/// file.
fn seal(file: &mut [u8]) {
    let n = file.len();
    file[12..16].copy_from_slice(&(n as u32).to_le_bytes());
    let crc = format::crc32(&file[..n - 4]);
    file[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

/// One raw layer record (activation linear): kind code, the two sizes, and where its weights are
/// (offset from the start of the weights area, and length).
struct Record {
    kind: u8,
    a: u32,
    b: u32,
    offset: u32,
    len: u32,
}

/// A version-2 file with these records (all linear), input shape `input`, and `weights` after
/// the layer table: any sizes, whether or not a converter could write them.
fn craft(input: (u16, u16), int8: bool, records: &[Record], weights: &[u8]) -> Vec<u8> {
    let start = format::HEADER_LEN + records.len() * format::RECORD_LEN;
    let mut file = vec![0u8; start + weights.len() + 4];
    file[..8].copy_from_slice(&format::MAGIC);
    file[8..10].copy_from_slice(&format::VERSION.to_le_bytes());
    file[10] = int8 as u8;
    file[11] = records.len() as u8;
    file[16..18].copy_from_slice(&input.0.to_le_bytes());
    file[18..20].copy_from_slice(&input.1.to_le_bytes());
    for (i, r) in records.iter().enumerate() {
        let at = format::HEADER_LEN + i * format::RECORD_LEN;
        let offset = if r.len > 0 {
            start as u32 + r.offset
        } else {
            0
        };
        file[at] = r.kind;
        for (field, v) in [(4, r.a), (8, r.b), (16, offset), (20, r.len)] {
            file[at + field..at + field + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    file[start..start + weights.len()].copy_from_slice(weights);
    seal(&mut file);
    file
}

/// An int8 weights blob with a sane head (input zero point -128, output zero point 0, scale 1,
/// multiplier 0.5) and zero biases and weights.
fn int8_blob(len: usize, outputs: usize) -> Vec<u8> {
    let mut blob = vec![0u8; len];
    blob[..4].copy_from_slice(&(-128i32).to_le_bytes());
    blob[8..12].copy_from_slice(&1f32.to_le_bytes());
    for o in 0..outputs {
        let at = 16 + 4 * (outputs + o);
        if let Some(m) = blob.get_mut(at..at + 4) {
            m.copy_from_slice(&(1i32 << 30).to_le_bytes());
        }
    }
    blob
}

const FLATTEN: Record = Record {
    kind: 4,
    a: 0,
    b: 0,
    offset: 0,
    len: 0,
};

fn dense(a: u32, b: u32, len: u32) -> Record {
    Record {
        kind: 1,
        a,
        b,
        offset: 0,
        len,
    }
}

/// A Dense of 65536 inputs and 65536 outputs has 2^32 weights: the product overflows `u32`. In
/// unchecked `usize` arithmetic a 32-bit build would wrap it to 0 and accept the weights length
/// of a layer without a kernel, which these files declare (a 64-bit build refused the length,
/// as bad weights).
#[test]
fn a_kernel_of_2_pow_32_weights_is_a_bad_shape() {
    let side = MAX_DIM as u32;
    // f32: (0 + 65536) * 4 bytes, the length a wrapped kernel size gives.
    let f32_len = side * 4;
    let file = craft(
        (2, 32768),
        false,
        &[FLATTEN, dense(side, side, f32_len)],
        &vec![0; f32_len as usize],
    );
    assert_eq!(
        Model::parse(&file).unwrap_err(),
        NnError::BadShape { index: 1 }
    );
    // int8: 16 + 12 * 65536 bytes and no kernel.
    let i8_len = 16 + 12 * side;
    let file = craft(
        (2, 32768),
        true,
        &[FLATTEN, dense(side, side, i8_len)],
        &int8_blob(i8_len as usize, MAX_DIM),
    );
    assert_eq!(
        Model::parse(&file).unwrap_err(),
        NnError::BadShape { index: 1 }
    );
}

/// A Conv1d of 65536 filters over 2^22 positions makes a tensor of 2^38 values, which wraps to
/// 0 in 32-bit arithmetic: unchecked, a 32-bit build would take it for an empty tensor below the
/// size limit (a 64-bit build refused it already).
#[test]
fn a_tensor_whose_size_overflows_u32_is_a_bad_shape() {
    let filters = MAX_DIM as u32;
    let len = 2 * filters * 4;
    let conv = Record {
        kind: 2,
        a: 1,
        b: filters,
        offset: 0,
        len,
    };
    // 128 x 32768 = 2^22 inputs, flattened to one row of 2^22 positions.
    let file = craft(
        (128, 32768),
        false,
        &[FLATTEN, conv],
        &vec![0; len as usize],
    );
    assert_eq!(
        Model::parse(&file).unwrap_err(),
        NnError::BadShape { index: 1 }
    );
}

/// An int8 Dense 65536 -> 65535 has 2^32 - 65536 weights, which fit in `u32`, but its weights
/// length (plus 16 + 12 * 65535 bytes of parameters) does not. Unchecked, a 32-bit build would
/// wrap it to 720,900 bytes, accept a file declaring that, and then panic splitting the biases
/// off (a 64-bit build refused the length already).
#[test]
fn int8_weights_whose_length_overflows_u32_are_bad_weights() {
    let (a, b) = (MAX_DIM as u32, MAX_DIM as u32 - 1);
    let wrapped = (a as u64 * b as u64 + 16 + 12 * b as u64 - (1u64 << 32)) as u32;
    assert_eq!(wrapped, 720_900);
    let file = craft(
        (2, 32768),
        true,
        &[FLATTEN, dense(a, b, wrapped)],
        &int8_blob(wrapped as usize, b as usize),
    );
    assert_eq!(
        Model::parse(&file).unwrap_err(),
        NnError::BadWeights { index: 1 }
    );
}

/// Sizes at `u32::MAX` and input shapes beyond the tensor limit: each is a bad shape of the
/// layer that carries it (the input is layer 0), and weights pointing past the end are bad
/// weights.
#[test]
fn huge_sizes_are_refused() {
    let big = u32::MAX;
    let cases: [(u16, u16, Record, NnError); 7] = [
        (1, 64, dense(big, 2, 0), NnError::BadShape { index: 0 }),
        (1, 64, dense(64, big, 0), NnError::BadShape { index: 0 }),
        (
            1,
            64,
            Record {
                kind: 2,
                a: big,
                b: big,
                offset: 0,
                len: 0,
            },
            NnError::BadShape { index: 0 },
        ),
        (
            1,
            64,
            Record {
                kind: 3,
                a: big,
                b: 0,
                offset: 0,
                len: 0,
            },
            NnError::BadShape { index: 0 },
        ),
        (u16::MAX, u16::MAX, FLATTEN, NnError::BadShape { index: 0 }),
        (
            1,
            64,
            Record {
                kind: 1,
                a: 64,
                b: 2,
                offset: big - 200,
                len: (64 * 2 + 2) * 4,
            },
            NnError::BadWeights { index: 0 },
        ),
        (1, 64, dense(64, 2, big), NnError::BadWeights { index: 0 }),
    ];
    for (k, (rows, cols, record, want)) in cases.into_iter().enumerate() {
        let file = craft((rows, cols), false, &[record], &[0; 64]);
        assert_eq!(Model::parse(&file).unwrap_err(), want, "case {k}");
    }
    // The declared length and the provenance length are checked against the buffer.
    let mut file = craft((1, 64), false, &[dense(64, 2, 520)], &[0; 520]);
    assert!(Model::parse(&file).is_ok());
    file[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        Model::parse(&file).unwrap_err(),
        NnError::Truncated { .. }
    ));
    seal(&mut file);
    file[56..58].copy_from_slice(&u16::MAX.to_le_bytes());
    seal(&mut file);
    assert!(matches!(
        Model::parse(&file).unwrap_err(),
        NnError::Truncated { .. }
    ));
}

/// One int8 layer with weights, in [`encode_int8`]'s terms.
#[derive(Clone, Debug)]
struct Q {
    activation: Activation,
    zero_points: (i32, i32, i32),
    scale: f32,
    bias: Vec<i32>,
    multiplier: Vec<i32>,
    shift: Vec<i32>,
    lut: Option<[i8; 256]>,
    weights: Vec<i8>,
}

/// Encodes int8 layers (`None`: a layer without weights of that kind) with input `input`. The
/// buffer is returned whatever [`format::encode`] says of it, with its verdict.
fn encode_int8(
    input: (u16, u16),
    layers: &[(LayerKind, Option<Q>)],
) -> (Vec<u8>, Result<usize, NnError>) {
    let specs: Vec<LayerSpec<'_>> = layers
        .iter()
        .map(|(kind, q)| LayerSpec {
            kind: *kind,
            activation: q.as_ref().map_or(Activation::Linear, |q| q.activation),
            kernel: &[],
            bias: &[],
            quant: q.as_ref().map(|q| QuantSpec {
                input_zero_point: q.zero_points.0,
                output_zero_point: q.zero_points.1,
                output_scale: q.scale,
                requant_zero_point: q.zero_points.2,
                bias: &q.bias,
                multiplier: &q.multiplier,
                shift: &q.shift,
                lut: q.lut.as_ref(),
                weights: &q.weights,
            }),
        })
        .collect();
    let header = Header {
        input,
        preprocess: SETTINGS,
        tree: "t",
        provenance: "crafted",
        int8: true,
    };
    let mut buf = vec![0u8; format::encoded_len(&header, &specs)];
    let verdict = format::encode(&header, &specs, &mut buf);
    (buf, verdict)
}

/// A linear int8 Dense 64 -> 1 whose every product is `(x - zin) * w`, with multiplier 0.5.
fn extreme_dense(zin: i32, w: i8, bias: i32) -> (LayerKind, Option<Q>) {
    (
        LayerKind::Dense {
            inputs: 64,
            outputs: 1,
        },
        Some(Q {
            activation: Activation::Linear,
            zero_points: (zin, 0, 0),
            scale: 1.0,
            bias: vec![bias],
            multiplier: vec![1 << 30],
            shift: vec![0],
            lut: None,
            weights: vec![w; 64],
        }),
    )
}

fn grid_of(n: usize, bits: impl Fn(usize) -> bool) -> Option<Grid> {
    let w = (1..=64).find(|&w| n.is_multiple_of(w) && n / w <= 64)?;
    let mut g = Grid::new(w, n / w);
    for i in 0..n {
        g.set_bit(i, bits(i));
    }
    Some(g)
}

/// Runs the naive int8 engine, and the fast one where it supports the model; where both run,
/// their outputs are bit-identical.
fn run_both(model: &Model<'_>, grid: &Grid) -> Result<Vec<f32>, NnError> {
    let mut ns = vec![0i8; int8::naive_scratch_len(model)];
    let mut a = vec![0f32; model.outputs()];
    int8::run_naive(model, grid, &mut ns, &mut a)?;
    if let Ok(len) = int8::scratch_len(model) {
        for kernel in crate::nn::kernel::Kernel::available().into_iter().flatten() {
            let mut es = vec![0i32; len];
            let mut b = vec![0f32; model.outputs()];
            int8::Engine::new(model, &mut es)?
                .with_kernel(kernel)
                .run(grid, &mut b)?;
            assert_eq!(
                a,
                b,
                "fast int8 ({}) differs from naive int8",
                kernel.name()
            );
        }
    }
    Ok(a)
}

/// The bias bound is exactly what the accumulator can take: with every product at its extreme
/// (`(-128 - 127) * -128 = +32640`, or `(127 + 128) * -128 = -32640`) the sum of a 64-input
/// layer whose bias is at [`max_int8_bias`] reaches `i32::MAX` (or `-i32::MAX`) and no further,
/// and one more is refused. Biases at `i32::MAX` and `i32::MIN` are refused in any layer.
#[test]
fn int8_biases_are_bounded_so_the_accumulator_cannot_overflow() {
    let limit = max_int8_bias(64) as i32;
    assert_eq!(limit, i32::MAX - 64 * 255 * 128);
    assert_eq!(format::MIN_INT8_BIAS_LIMIT, (1 << 23) - 1);
    // All cells clear: every input is -128, 255 below the zero point 127.
    let (file, verdict) = encode_int8((1, 64), &[extreme_dense(127, -128, limit)]);
    assert!(verdict.is_ok(), "{verdict:?}");
    let model = Model::parse(&file).unwrap();
    let out = run_both(&model, &grid_of(64, |_| false).unwrap()).unwrap();
    assert_eq!(out, [127.0], "i32::MAX requantises to the int8 maximum");
    // All cells set: every input is 127, 255 above the zero point -128 (the fast engine runs it).
    let (file, verdict) = encode_int8((1, 64), &[extreme_dense(-128, -128, -limit)]);
    assert!(verdict.is_ok(), "{verdict:?}");
    let model = Model::parse(&file).unwrap();
    assert!(int8::scratch_len(&model).is_ok());
    let out = run_both(&model, &grid_of(64, |_| true).unwrap()).unwrap();
    assert_eq!(out, [-128.0]);
    for bias in [limit + 1, -limit - 1, i32::MAX, i32::MIN] {
        let (file, verdict) = encode_int8((1, 64), &[extreme_dense(127, -128, bias)]);
        let want = NnError::BiasOutOfRange {
            index: 0,
            output: 0,
        };
        assert_eq!(verdict, Err(want), "bias {bias}");
        assert_eq!(Model::parse(&file).unwrap_err(), want, "bias {bias}");
    }
    // In a shipped model: layer 1, output 7, patched to i32::MAX.
    let mut file = MLP_I8.to_vec();
    let (start, outputs) = param_blocks(&file)[1];
    assert!(outputs > 7);
    file[start + 16 + 4 * 7..start + 20 + 4 * 7].copy_from_slice(&i32::MAX.to_le_bytes());
    seal(&mut file);
    assert_eq!(
        Model::parse(&file).unwrap_err(),
        NnError::BiasOutOfRange {
            index: 1,
            output: 7
        }
    );
}

/// An int8 output scale up to [`format::MAX_OUTPUT_SCALE`] dequantises every output value to a
/// finite number; a larger one (which made `scale * 127` infinite) is refused.
#[test]
fn int8_output_scales_keep_outputs_finite() {
    let (base, verdict) = encode_int8((1, 64), &[extreme_dense(127, -128, 0)]);
    verdict.unwrap();
    let at = param_blocks(&base)[0].0 + 8;
    let with_scale = |scale: f32| {
        let mut file = base.clone();
        file[at..at + 4].copy_from_slice(&scale.to_le_bytes());
        seal(&mut file);
        file
    };
    let file = with_scale(format::MAX_OUTPUT_SCALE);
    let model = Model::parse(&file).unwrap();
    // All cells clear: 64 x 32640, halved, saturates at 127.
    let out = run_both(&model, &grid_of(64, |_| false).unwrap()).unwrap();
    assert_eq!(out, [127.0 * format::MAX_OUTPUT_SCALE]);
    assert!(out[0].is_finite());
    for scale in [f32::MAX, f32::INFINITY, f32::NAN, 0.0, -1.0] {
        assert_eq!(
            Model::parse(&with_scale(scale)).unwrap_err(),
            NnError::BadWeights { index: 0 },
            "scale {scale}"
        );
    }
}

/// Every shipped int8 model keeps its biases well inside the bound.
#[test]
fn shipped_int8_models_are_within_the_bias_bound() {
    for file in [MLP_I8, CNN_I8] {
        let model = Model::parse(file).unwrap();
        assert!(model.is_int8());
        let worst = model
            .layers()
            .iter()
            .filter(|l| l.quant().is_some())
            .flat_map(|l| {
                let outputs = match l.kind {
                    LayerKind::Dense { outputs, .. } => outputs,
                    LayerKind::Conv1d { filters, .. } => filters,
                    _ => 0,
                };
                (0..outputs as usize).map(|o| l.bq(o).unsigned_abs())
            })
            .max()
            .unwrap();
        assert!(worst < format::MIN_INT8_BIAS_LIMIT, "{worst}");
    }
}

/// Each int8 layer's parameter block: file offset and output count, read from the layer table
/// of a file that parses.
fn param_blocks(file: &[u8]) -> Vec<(usize, usize)> {
    let version = u16::from_le_bytes([file[8], file[9]]);
    let header = if version == 1 { 60 } else { format::HEADER_LEN };
    let prov = u16::from_le_bytes([file[56], file[57]]) as usize;
    let records = header + prov.next_multiple_of(4);
    let word = |at: usize| u32::from_le_bytes(file[at..at + 4].try_into().unwrap()) as usize;
    (0..file[11] as usize)
        .map(|i| records + i * format::RECORD_LEN)
        .filter(|&r| word(r + 20) > 0)
        .map(|r| (word(r + 16), word(r + 8)))
        .collect()
}

/// A random small int8 model of `n` inputs that both engines run: an MLP (Dense stack) or a CNN
/// (Conv1d, pool, Dense, Dense, Flatten, Dense), with random zero points, scales, biases,
/// multipliers, shifts, softsign tables and weights (-128 included).
fn small_int8_model(seed: u64, cnn: bool, n: usize) -> Vec<u8> {
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let acts = [Activation::Linear, Activation::Relu, Activation::Softsign];
    let mut layer = |kind: LayerKind, terms: usize, outputs: usize, zin: Option<i32>, act| {
        let mut r = || next();
        let zp = |v: u64| (v % 256) as i32 - 128;
        let q = Q {
            activation: act,
            zero_points: (zin.unwrap_or_else(|| zp(r())), zp(r()), zp(r())),
            scale: 1.0 / (1 + r() % 200) as f32,
            bias: (0..outputs)
                .map(|_| (r() % (1 << 17)) as i32 - (1 << 16))
                .collect(),
            multiplier: (0..outputs)
                .map(|_| (1 << 30) + (r() % (1 << 30)) as i32)
                .collect(),
            shift: (0..outputs).map(|_| -((r() % 12) as i32)).collect(),
            lut: (act == Activation::Softsign).then(|| core::array::from_fn(|_| r() as i8)),
            weights: (0..terms * outputs).map(|_| r() as i8).collect(),
        };
        (kind, Some(q))
    };
    let dense_kind = |i: usize, o: usize| LayerKind::Dense {
        inputs: i as u32,
        outputs: o as u32,
    };
    let layers = if cnn {
        let (k, f, pool) = (
            1 + (seed % 4) as usize,
            6 + (seed % 5) as usize,
            2 + (seed % 2) as usize,
        );
        let (rows, len) = (f / pool, n - k + 1);
        let (h, h2) = (5 + (seed % 4) as usize, 3 + (seed % 3) as usize);
        let conv = LayerKind::Conv1d {
            kernel: k as u32,
            filters: f as u32,
        };
        vec![
            layer(conv, k, f, Some(-128), Activation::Softsign),
            (LayerKind::MaxPoolRows { pool: pool as u32 }, None),
            layer(dense_kind(len, h), len, h, None, acts[(seed % 2) as usize]),
            layer(dense_kind(h, h2), h, h2, None, Activation::Softsign),
            (LayerKind::Flatten, None),
            layer(
                dense_kind(rows * h2, 2),
                rows * h2,
                2,
                None,
                Activation::Linear,
            ),
        ]
    } else {
        // Every fourth model is wide enough for the int8 kernels' SIMD blocks and their tails.
        let (h1, h2) = if seed.is_multiple_of(4) {
            (33 + (seed % 31) as usize, 17 + (seed % 15) as usize)
        } else {
            (4 + (seed % 7) as usize, 3 + (seed % 5) as usize)
        };
        vec![
            layer(
                dense_kind(n, h1),
                n,
                h1,
                Some(-128),
                acts[(seed % 3) as usize],
            ),
            layer(
                dense_kind(h1, h2),
                h1,
                h2,
                None,
                acts[((seed / 3) % 3) as usize],
            ),
            layer(dense_kind(h2, 2), h2, 2, None, Activation::Linear),
        ]
    };
    let (file, verdict) = encode_int8((1, n as u16), &layers);
    verdict.unwrap();
    file
}

/// The models the corruption property starts from run on both engines (so it compares them).
#[test]
fn the_uncorrupted_int8_models_run_on_both_engines() {
    let mut files: Vec<Vec<u8>> = vec![MLP_I8.to_vec(), CNN_I8.to_vec()];
    for seed in 0..8 {
        files.push(small_int8_model(seed, seed % 2 == 1, 64));
    }
    for file in &files {
        let model = Model::parse(file).unwrap();
        assert!(int8::scratch_len(&model).is_ok());
        let grid = grid_of(model.inputs(), |i| i % 7 == 0).unwrap();
        assert!(run_both(&model, &grid).is_ok());
    }
}

/// The fast engines stream one input row through a Dense head; a model whose input has several
/// rows is refused by them (the naive engines run it, row by row).
#[test]
fn the_fast_engines_refuse_a_dense_head_on_several_input_rows() {
    let dense = |i, o| LayerKind::Dense {
        inputs: i,
        outputs: o,
    };
    let (w0, b0, w1, b1) = (
        vec![0.25f32; 8 * 4],
        [0.5f32; 4],
        vec![1f32; 8 * 2],
        [0f32; 2],
    );
    let spec = |kind, kernel, bias| LayerSpec {
        kind,
        activation: Activation::Linear,
        kernel,
        bias,
        quant: None,
    };
    let layers = [
        spec(dense(8, 4), &w0[..], &b0[..]),
        spec(LayerKind::Flatten, &[][..], &[][..]),
        spec(dense(8, 2), &w1[..], &b1[..]),
    ];
    let header = Header {
        input: (2, 8),
        preprocess: SETTINGS,
        tree: "",
        provenance: "",
        int8: false,
    };
    let mut file = vec![0u8; format::encoded_len(&header, &layers)];
    format::encode(&header, &layers, &mut file).unwrap();
    let model = Model::parse(&file).unwrap();
    let grid = grid_of(16, |i| i >= 8).unwrap();
    let mut ns = vec![0f32; naive::scratch_len(&model)];
    let mut out = [0f32; 2];
    naive::run(&model, &grid, &mut ns, &mut out).unwrap();
    // Row 0: 4 x 0.5; row 1: 4 x (0.5 + 8 x 0.25); flattened and summed by ones.
    assert_eq!(out, [12.0, 12.0]);
    assert!(matches!(
        fast::scratch_len(&model),
        Err(NnError::FastUnsupported { index: 0 })
    ));
    let mut fs = vec![0f32; 1024];
    assert!(matches!(
        fast::Engine::new(&model, &mut fs),
        Err(NnError::FastUnsupported { index: 0 })
    ));

    let q = |terms: usize, outputs: usize| Q {
        activation: Activation::Linear,
        zero_points: (-128, 0, 0),
        scale: 1.0,
        bias: vec![0; outputs],
        multiplier: vec![1 << 30; outputs],
        shift: vec![0; outputs],
        lut: None,
        weights: vec![1; terms * outputs],
    };
    let (file, verdict) = encode_int8(
        (2, 8),
        &[
            (dense(8, 4), Some(q(8, 4))),
            (LayerKind::Flatten, None),
            (
                dense(8, 2),
                Some(Q {
                    zero_points: (0, 0, 0),
                    ..q(8, 2)
                }),
            ),
        ],
    );
    verdict.unwrap();
    let model = Model::parse(&file).unwrap();
    assert!(run_both(&model, &grid).is_ok());
    assert!(matches!(
        int8::scratch_len(&model),
        Err(NnError::FastUnsupported { index: 0 })
    ));
    let mut es = vec![0i32; 1024];
    assert!(matches!(
        int8::Engine::new(&model, &mut es),
        Err(NnError::FastUnsupported { index: 0 })
    ));
}

/// An activation on a Flatten layer is applied by both f32 engines (the fast one used to skip
/// it).
#[test]
fn the_fast_engine_applies_the_activation_of_flatten() {
    let (w0, b0, w1, b1) = (
        [0f32; 8 * 4],
        [-1f32, 2.0, -3.0, 4.0],
        [1f32; 4 * 2],
        [0f32; 2],
    );
    let spec = |kind, activation, kernel, bias| LayerSpec {
        kind,
        activation,
        kernel,
        bias,
        quant: None,
    };
    let dense = |i, o| LayerKind::Dense {
        inputs: i,
        outputs: o,
    };
    let layers = [
        spec(dense(8, 4), Activation::Linear, &w0[..], &b0[..]),
        spec(LayerKind::Flatten, Activation::Relu, &[][..], &[][..]),
        spec(dense(4, 2), Activation::Linear, &w1[..], &b1[..]),
    ];
    let header = Header {
        input: (1, 8),
        preprocess: SETTINGS,
        tree: "",
        provenance: "",
        int8: false,
    };
    let mut file = vec![0u8; format::encoded_len(&header, &layers)];
    format::encode(&header, &layers, &mut file).unwrap();
    let model = Model::parse(&file).unwrap();
    let grid = grid_of(8, |i| i % 2 == 0).unwrap();
    let (mut a, mut b) = ([0f32; 2], [0f32; 2]);
    let mut ns = vec![0f32; naive::scratch_len(&model)];
    naive::run(&model, &grid, &mut ns, &mut a).unwrap();
    let mut fs = vec![0f32; fast::scratch_len(&model).unwrap()];
    fast::Engine::new(&model, &mut fs)
        .unwrap()
        .run(&grid, &mut b)
        .unwrap();
    // relu(-1, 2, -3, 4) summed by ones.
    assert_eq!((a, b), ([6.0; 2], [6.0; 2]));
}

/// Values a corrupted parameter word takes: the extremes that overflow, the edges of the bias
/// bound, and anything.
fn word() -> impl Strategy<Value = i32> {
    prop_oneof![
        Just(i32::MAX),
        Just(i32::MIN),
        Just(format::MIN_INT8_BIAS_LIMIT as i32),
        Just(format::MIN_INT8_BIAS_LIMIT as i32 + 1),
        Just(max_int8_bias(1024) as i32 + 1),
        Just(-(max_int8_bias(1024) as i32) - 1),
        any::<i32>(),
    ]
}

proptest! {
    // TG_FUZZ_CASES=100000 for a long run.
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("TG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(500)
    ))]

    /// Corrupted int8 model files (the shipped two and random small ones): an error, or (when a
    /// corruption still makes a consistent file) a model both engines run with bit-identical
    /// results — never a panic, and never an overflowing accumulator. Bytes are overwritten
    /// anywhere, in the header and layer table, and whole words in the layers' parameter
    /// blocks (zero points, scale, biases, multipliers, shifts); the CRC is mostly recomputed
    /// so that the structural checks behind it are exercised.
    #[test]
    fn corrupted_int8_files_never_panic(
        which in 0usize..4, seed in any::<u64>(),
        bytes in prop::collection::vec((0usize..3, any::<usize>(), any::<u8>()), 0..5),
        words in prop::collection::vec((any::<usize>(), any::<usize>(), word()), 0..3),
        fix_crc in prop::bool::weighted(0.9), cut in prop::option::weighted(0.05, any::<usize>()),
    ) {
        let mut file = match which {
            0 => MLP_I8.to_vec(),
            1 => CNN_I8.to_vec(),
            k => small_int8_model(seed, k == 3, 64),
        };
        let blocks = param_blocks(&file);
        let body = file.len() - 4;
        let table_end = blocks.iter().map(|b| b.0).min().unwrap_or(body);
        for (region, at, v) in bytes {
            let at = match region {
                0 => at % body,
                1 => at % table_end,
                _ => {
                    let (start, outputs) = blocks[at % blocks.len()];
                    start + (at / blocks.len()) % (16 + 12 * outputs)
                }
            };
            file[at] = v;
        }
        for (block, index, v) in words {
            let (start, outputs) = blocks[block % blocks.len()];
            let at = start + 4 * (index % (4 + 3 * outputs));
            file[at..at + 4].copy_from_slice(&v.to_le_bytes());
        }
        if fix_crc {
            let crc = format::crc32(&file[..body]);
            file[body..].copy_from_slice(&crc.to_le_bytes());
        }
        if let Some(c) = cut {
            file.truncate(c % (file.len() + 1));
        }
        match Model::parse(&file) {
            Err(e) => prop_assert!(!e.to_string().is_empty()),
            Ok(model) => {
                let grid = grid_of(model.inputs(), |i| (i as u64 ^ seed).is_multiple_of(5));
                if let Some(grid) = grid.filter(|_| naive::scratch_len(&model) < 1 << 22) {
                    if model.is_int8() {
                        if let Ok(out) = run_both(&model, &grid) {
                            prop_assert!(out.iter().all(|v| v.is_finite()), "{out:?}");
                        }
                    } else {
                        // The precision byte was hit and the rest still reads as f32.
                        let mut ns = vec![0f32; naive::scratch_len(&model)];
                        let mut out = vec![0f32; model.outputs()];
                        let _ = naive::run(&model, &grid, &mut ns, &mut out);
                        if let Ok(len) = fast::scratch_len(&model) {
                            let mut fs = vec![0f32; len];
                            if let Ok(mut e) = fast::Engine::new(&model, &mut fs) {
                                let _ = e.run(&grid, &mut out);
                            }
                        }
                    }
                }
            }
        }
    }
}
