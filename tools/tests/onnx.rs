//! The ONNX reader: the paper's two Keras models exported to ONNX (jax2onnx) read, lowered and
//! run by both engines against Keras's own outputs, their weights against the safetensors
//! reader's; small synthetic graphs in the tf2onnx / torch.onnx style (Gemm with transB,
//! BatchNormalization, Flatten, Dropout, Transpose → Conv → Transpose, Transpose → MaxPool)
//! built by a tiny protobuf encoder; clear errors for unsupported graphs; and no panic on
//! truncated or garbled files.

use std::path::PathBuf;

use serde_json::Value;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{Activation, Model, fast, naive};
use trajguide_core::preprocess::Grid;
use trajguide_tools::model::source::{SourceLayer, SourceModel};
use trajguide_tools::model::{lower, onnx, safetensors};

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/nn")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn read_onnx(name: &str) -> SourceModel {
    onnx::read(&fixture(&format!("{name}.onnx"))).unwrap_or_else(|e| panic!("{name}: {e:#}"))
}

fn grid_of(bits: &str) -> Grid {
    let mut g = Grid::new(32, 32);
    for (i, c) in bits.bytes().enumerate() {
        g.set_bit(i, c == b'1');
    }
    g
}

fn check_against_keras(name: &str, parameters: usize) {
    let source = read_onnx(name);
    assert_eq!(source.inputs, 1024, "{name}: inputs");
    assert_eq!(
        source.keras_parameters(),
        parameters,
        "{name}: Keras parameter count\n{}",
        source.table()
    );
    let layers = lower::lower(&source).unwrap();
    let file = lower::encode(&layers, source.inputs, SETTINGS, "rr_line", "test").unwrap();
    let model = Model::parse(&file).unwrap();
    let reference: Value = serde_json::from_slice(&fixture("reference.json")).unwrap();
    let inputs = reference["inputs"].as_array().unwrap();
    let outputs = reference[name].as_array().unwrap();
    assert!(inputs.len() >= 32);
    let mut ns = vec![0f32; naive::scratch_len(&model)];
    let mut fs = vec![0f32; fast::scratch_len(&model).unwrap()];
    let mut engine = fast::Engine::new(&model, &mut fs).unwrap();
    let (mut worst_naive, mut worst_fast) = (0f32, 0f32);
    for (x, y) in inputs.iter().zip(outputs) {
        let grid = grid_of(x.as_str().unwrap());
        let want: Vec<f32> = y
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let (mut a, mut b) = ([0f32; 2], [0f32; 2]);
        naive::run(&model, &grid, &mut ns, &mut a).unwrap();
        engine.run(&grid, &mut b).unwrap();
        for k in 0..2 {
            worst_naive = worst_naive.max((a[k] - want[k]).abs());
            worst_fast = worst_fast.max((b[k] - want[k]).abs());
        }
    }
    assert!(
        worst_naive <= 1e-5,
        "{name}: naive engine differs from Keras by {worst_naive}"
    );
    assert!(
        worst_fast <= 1e-5,
        "{name}: fast engine differs from Keras by {worst_fast}"
    );
}

#[test]
fn mlp_matches_keras() {
    check_against_keras("mlp", 409_102);
}

#[test]
fn cnn_matches_keras() {
    check_against_keras("cnn", 265_519);
}

/// The layers without names and without Dropout (which the exporter drops).
fn structure(m: &SourceModel) -> Vec<SourceLayer> {
    m.layers
        .iter()
        .filter(|l| !matches!(l, SourceLayer::Dropout { .. }))
        .cloned()
        .map(|mut l| {
            match &mut l {
                SourceLayer::Dense { name, .. }
                | SourceLayer::Conv1d { name, .. }
                | SourceLayer::BatchNorm { name, .. } => name.clear(),
                _ => {}
            }
            l
        })
        .collect()
}

fn check_against_safetensors(name: &str) {
    let from_onnx = read_onnx(name);
    let from_st = safetensors::read(&fixture(&format!("{name}.safetensors"))).unwrap();
    assert_eq!(from_onnx.inputs, from_st.inputs);
    let (a, b) = (structure(&from_onnx), structure(&from_st));
    let kinds = |v: &[SourceLayer]| v.iter().map(SourceLayer::describe).collect::<Vec<_>>();
    assert_eq!(kinds(&a), kinds(&b), "{name}: layer structure");
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(x == y, "{name}: layer {i} ({}) differs", x.describe());
    }
}

#[test]
fn mlp_weights_equal_the_safetensors_ones() {
    check_against_safetensors("mlp");
}

#[test]
fn cnn_weights_equal_the_safetensors_ones() {
    check_against_safetensors("cnn");
}

#[test]
fn cnn_layout_is_read_from_the_transposes() {
    let m = read_onnx("cnn");
    let convs: Vec<(usize, bool)> = m
        .layers
        .iter()
        .filter_map(|l| match l {
            SourceLayer::Conv1d {
                size,
                channels_first,
                activation,
                ..
            } => {
                assert_eq!(*activation, Activation::Softsign);
                Some((*size, *channels_first))
            }
            _ => None,
        })
        .collect();
    assert_eq!(convs, [(3, true), (1, false)]);
    assert!(m.layers.contains(&SourceLayer::MaxPool { pool: 3 }));
}

// ---------------------------------------------------------------------------------------------
// A minimal protobuf encoder for synthetic ONNX graphs.

fn varint(mut v: u64, out: &mut Vec<u8>) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

fn key(field: u64, wire: u64, out: &mut Vec<u8>) {
    varint(field << 3 | wire, out);
}

fn bytes(field: u64, b: &[u8], out: &mut Vec<u8>) {
    key(field, 2, out);
    varint(b.len() as u64, out);
    out.extend_from_slice(b);
}

fn int(field: u64, v: i64, out: &mut Vec<u8>) {
    key(field, 0, out);
    varint(v as u64, out);
}

fn packed_ints(field: u64, vs: &[i64], out: &mut Vec<u8>) {
    let mut p = Vec::new();
    for &v in vs {
        varint(v as u64, &mut p);
    }
    bytes(field, &p, out);
}

/// A FLOAT tensor, in `raw_data` or (packed) `float_data`.
fn tensor(name: &str, dims: &[i64], data: &[f32], raw: bool) -> Vec<u8> {
    let mut t = Vec::new();
    packed_ints(1, dims, &mut t);
    int(2, 1, &mut t);
    let le: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    bytes(if raw { 9 } else { 4 }, &le, &mut t);
    bytes(8, name.as_bytes(), &mut t);
    t
}

/// An INT64 tensor in `int64_data`, dims unpacked.
fn tensor_i64(name: &str, dims: &[i64], data: &[i64]) -> Vec<u8> {
    let mut t = Vec::new();
    for &d in dims {
        int(1, d, &mut t);
    }
    int(2, 7, &mut t);
    packed_ints(7, data, &mut t);
    bytes(8, name.as_bytes(), &mut t);
    t
}

enum A<'a> {
    I(&'a str, i64),
    F(&'a str, f32),
    Is(&'a str, &'a [i64]),
}

fn node(op: &str, name: &str, ins: &[&str], outs: &[&str], attrs: &[A<'_>]) -> Vec<u8> {
    let mut n = Vec::new();
    for i in ins {
        bytes(1, i.as_bytes(), &mut n);
    }
    for o in outs {
        bytes(2, o.as_bytes(), &mut n);
    }
    bytes(3, name.as_bytes(), &mut n);
    bytes(4, op.as_bytes(), &mut n);
    for a in attrs {
        let mut m = Vec::new();
        match a {
            A::I(k, v) => {
                bytes(1, k.as_bytes(), &mut m);
                int(3, *v, &mut m);
                int(20, 2, &mut m);
            }
            A::F(k, v) => {
                bytes(1, k.as_bytes(), &mut m);
                key(2, 5, &mut m);
                m.extend_from_slice(&v.to_le_bytes());
                int(20, 1, &mut m);
            }
            A::Is(k, vs) => {
                bytes(1, k.as_bytes(), &mut m);
                for &v in *vs {
                    int(8, v, &mut m); // unpacked, as older writers do
                }
                int(20, 7, &mut m);
            }
        }
        bytes(5, &m, &mut n);
    }
    n
}

/// A FLOAT value info; `None` dims are the symbolic batch.
fn value_info(name: &str, dims: &[Option<i64>]) -> Vec<u8> {
    let mut shape = Vec::new();
    for d in dims {
        let mut dim = Vec::new();
        match d {
            Some(v) => int(1, *v, &mut dim),
            None => bytes(2, b"N", &mut dim),
        }
        bytes(1, &dim, &mut shape);
    }
    let mut tt = Vec::new();
    int(1, 1, &mut tt);
    bytes(2, &shape, &mut tt);
    let mut ty = Vec::new();
    bytes(1, &tt, &mut ty);
    let mut v = Vec::new();
    bytes(1, name.as_bytes(), &mut v);
    bytes(2, &ty, &mut v);
    v
}

fn model(nodes: &[Vec<u8>], inits: &[Vec<u8>], input: &[u8], output: &[u8]) -> Vec<u8> {
    let mut g = Vec::new();
    for n in nodes {
        bytes(1, n, &mut g);
    }
    bytes(2, b"synthetic", &mut g);
    for t in inits {
        bytes(5, t, &mut g);
    }
    bytes(11, input, &mut g);
    bytes(12, output, &mut g);
    let mut opset = Vec::new();
    bytes(1, b"", &mut opset);
    int(2, 17, &mut opset);
    let mut m = Vec::new();
    int(1, 8, &mut m);
    bytes(2, b"test", &mut m);
    bytes(8, &opset, &mut m);
    bytes(7, &g, &mut m);
    m
}

fn seq(n: usize, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|i| (i as f32 - n as f32 / 2.0) * scale)
        .collect()
}

/// tf2onnx / torch.onnx style: Reshape(-1, 2, 3) → Transpose → Conv k1 → Transpose → Relu →
/// Flatten → Gemm(transB) → Relu → BatchNormalization → Dropout → Identity → MatMul → Add.
fn torch_style() -> (Vec<u8>, SourceModel) {
    let wc = seq(4 * 3, 0.1); // [4, 3, 1]
    let bc = seq(4, 0.01);
    let wg = seq(5 * 8, 0.05); // [5, 8] (out, in)
    let cg = seq(5, 0.02);
    let (s, b, m, v) = (seq(5, 0.3), seq(5, 0.2), seq(5, 0.1), vec![0.5f32; 5]);
    let w2 = seq(5 * 2, 0.07);
    let b2 = vec![0.25, -0.5];
    let inits = [
        tensor_i64("shape", &[3], &[-1, 2, 3]),
        tensor("wc", &[4, 3, 1], &wc, false),
        tensor("bc", &[4], &bc, true),
        tensor("wg", &[5, 8], &wg, true),
        tensor("cg", &[5], &cg, false),
        tensor("s", &[5], &s, true),
        tensor("b", &[5], &b, true),
        tensor("m", &[5], &m, true),
        tensor("v", &[5], &v, true),
        tensor("ratio", &[], &[0.25], true),
        tensor("w2", &[5, 2], &w2, true),
        tensor("b2", &[2], &b2, true),
    ];
    let perm = A::Is("perm", &[0, 2, 1]);
    let nodes = [
        node("Reshape", "reshape", &["x", "shape"], &["r"], &[]),
        node("Transpose", "to_ncw", &["r"], &["t"], &[perm]),
        node(
            "Conv",
            "conv",
            &["t", "wc", "bc"],
            &["cv"],
            &[
                A::Is("kernel_shape", &[1]),
                A::Is("strides", &[1]),
                A::Is("pads", &[0, 0]),
            ],
        ),
        node(
            "Transpose",
            "to_nwc",
            &["cv"],
            &["ct"],
            &[A::Is("perm", &[0, 2, 1])],
        ),
        node("Relu", "conv_relu", &["ct"], &["rl"], &[]),
        node("Flatten", "flatten", &["rl"], &["fl"], &[A::I("axis", 1)]),
        node(
            "Gemm",
            "fc1",
            &["fl", "wg", "cg"],
            &["g"],
            &[A::I("transB", 1), A::F("alpha", 1.0), A::F("beta", 1.0)],
        ),
        node("Relu", "fc1_relu", &["g"], &["gr"], &[]),
        node(
            "BatchNormalization",
            "bn",
            &["gr", "s", "b", "m", "v"],
            &["bn_out"],
            &[A::F("epsilon", 1e-3)],
        ),
        node("Dropout", "drop", &["bn_out", "ratio"], &["dr"], &[]),
        node("Identity", "id", &["dr"], &["idn"], &[]),
        node("MatMul", "fc2", &["idn", "w2"], &["mm"], &[]),
        node("Add", "fc2_bias", &["mm", "b2"], &["y"], &[]),
    ];
    let file = model(
        &nodes,
        &inits,
        &value_info("x", &[None, Some(6)]),
        &value_info("y", &[None, Some(2)]),
    );
    // Keras layouts: conv [k][c][f] = wc[f][c][0]; dense [in][out] = wg[out][in].
    let mut conv_k = vec![0f32; 12];
    for f in 0..4 {
        for c in 0..3 {
            conv_k[c * 4 + f] = wc[f * 3 + c];
        }
    }
    let mut dense_k = vec![0f32; 40];
    for o in 0..5 {
        for i in 0..8 {
            dense_k[i * 5 + o] = wg[o * 8 + i];
        }
    }
    let expected = SourceModel {
        inputs: 6,
        layers: vec![
            SourceLayer::Reshape { shape: (2, 3) },
            SourceLayer::Conv1d {
                name: "conv".into(),
                size: 1,
                channels: 3,
                filters: 4,
                kernel: conv_k,
                bias: bc,
                activation: Activation::Relu,
                channels_first: false,
            },
            SourceLayer::Flatten,
            SourceLayer::Dense {
                name: "fc1".into(),
                inputs: 8,
                outputs: 5,
                kernel: dense_k,
                bias: cg,
                activation: Activation::Relu,
            },
            SourceLayer::BatchNorm {
                name: "bn".into(),
                gamma: s,
                beta: b,
                mean: m,
                variance: v,
                epsilon: 1e-3,
            },
            SourceLayer::Dropout { rate: 0.25 },
            SourceLayer::Dense {
                name: "fc2".into(),
                inputs: 5,
                outputs: 2,
                kernel: w2,
                bias: b2,
                activation: Activation::Linear,
            },
        ],
    };
    (file, expected)
}

/// A channels-first Conv with its bias input, Transpose → MaxPool over the filters →
/// Transpose, Flatten via Reshape(0, -1), a folded affine map (Mul, Add), MatMul.
fn channels_first_style() -> (Vec<u8>, SourceModel) {
    let w = seq(4 * 3, 0.1); // [4, 1, 3]
    let bias = seq(4, 0.05);
    let scale = seq(16, 0.1);
    let shift = seq(16, 0.03);
    let wd = seq(16 * 2, 0.01);
    let inits = [
        tensor("w", &[4, 1, 3], &w, true),
        tensor("bias", &[4], &bias, true),
        tensor_i64("flat", &[2], &[0, -1]),
        tensor("scale", &[1, 16], &scale, true),
        tensor("shift", &[16], &shift, false),
        tensor("wd", &[16, 2], &wd, true),
    ];
    let nodes = [
        node("Conv", "conv", &["x", "w", "bias"], &["c"], &[]),
        node("Softsign", "act", &["c"], &["a"], &[]),
        node(
            "Transpose",
            "t1",
            &["a"],
            &["t"],
            &[A::Is("perm", &[0, 2, 1])],
        ),
        node(
            "MaxPool",
            "pool",
            &["t"],
            &["p"],
            &[A::Is("kernel_shape", &[2]), A::Is("strides", &[2])],
        ),
        node(
            "Transpose",
            "t2",
            &["p"],
            &["q"],
            &[A::Is("perm", &[0, 2, 1])],
        ),
        node("Reshape", "flatten", &["q", "flat"], &["f"], &[]),
        node("Mul", "affine", &["f", "scale"], &["ms"], &[]),
        node("Add", "affine_shift", &["shift", "ms"], &["sh"], &[]),
        node("MatMul", "dense", &["sh", "wd"], &["y"], &[]),
    ];
    let file = model(
        &nodes,
        &inits,
        &value_info("x", &[None, Some(1), Some(10)]),
        &value_info("y", &[None, Some(2)]),
    );
    let mut conv_k = vec![0f32; 12];
    for f in 0..4 {
        for k in 0..3 {
            conv_k[k * 4 + f] = w[f * 3 + k];
        }
    }
    let expected = SourceModel {
        inputs: 10,
        layers: vec![
            SourceLayer::Reshape { shape: (1, 10) },
            SourceLayer::Conv1d {
                name: "conv".into(),
                size: 3,
                channels: 1,
                filters: 4,
                kernel: conv_k,
                bias,
                activation: Activation::Softsign,
                channels_first: true,
            },
            SourceLayer::MaxPool { pool: 2 },
            SourceLayer::Flatten,
            SourceLayer::BatchNorm {
                name: "affine".into(),
                gamma: scale,
                beta: shift,
                mean: vec![0.0; 16],
                variance: vec![1.0; 16],
                epsilon: 0.0,
            },
            SourceLayer::Dense {
                name: "dense".into(),
                inputs: 16,
                outputs: 2,
                kernel: wd,
                bias: vec![0.0; 2],
                activation: Activation::Linear,
            },
        ],
    };
    (file, expected)
}

#[test]
fn torch_style_graph_maps_onto_keras_layers() {
    let (file, expected) = torch_style();
    let got = onnx::read(&file).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(got, expected);
}

#[test]
fn channels_first_graph_maps_onto_keras_layers() {
    let (file, expected) = channels_first_style();
    let got = onnx::read(&file).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(got, expected);
    // And it converts and runs: 10 inputs are not a grid, so only lower it.
    lower::lower(&got).unwrap();
}

fn error_of(nodes: &[Vec<u8>], inits: &[Vec<u8>], input: &[Option<i64>]) -> String {
    let file = model(
        nodes,
        inits,
        &value_info("x", input),
        &value_info("y", &[None, Some(2)]),
    );
    format!("{:#}", onnx::read(&file).unwrap_err())
}

#[test]
fn unsupported_graphs_are_errors_naming_the_node() {
    let w = tensor("w", &[4, 2], &seq(8, 0.1), true);
    let e = error_of(
        &[
            node("MatMul", "fc", &["x", "w"], &["h"], &[]),
            node("Sigmoid", "squash", &["h"], &["y"], &[]),
        ],
        std::slice::from_ref(&w),
        &[None, Some(4)],
    );
    assert!(e.contains("squash") && e.contains("Sigmoid"), "{e}");

    let e = error_of(
        &[
            node("Identity", "skip", &["x"], &["h"], &[]),
            node("Add", "residual", &["h", "x"], &["y"], &[]),
        ],
        &[],
        &[None, Some(2)],
    );
    assert!(e.contains("residual") && e.contains("sequential"), "{e}");

    // A later node reading an earlier activation (a branch).
    let e = error_of(
        &[
            node("MatMul", "fc", &["x", "w"], &["h"], &[]),
            node("Relu", "side", &["x"], &["y"], &[]),
        ],
        std::slice::from_ref(&w),
        &[None, Some(4)],
    );
    assert!(e.contains("side") && e.contains("sequential"), "{e}");

    // Pooling over the columns of a (rows, cols) activation.
    let e = error_of(
        &[node(
            "MaxPool",
            "pool_cols",
            &["x"],
            &["y"],
            &[A::Is("kernel_shape", &[2]), A::Is("strides", &[2])],
        )],
        &[],
        &[None, Some(1), Some(4)],
    );
    assert!(e.contains("pool_cols") && e.contains("MaxPool"), "{e}");

    // A strided convolution.
    let e = error_of(
        &[node(
            "Conv",
            "strided",
            &["x", "w3"],
            &["y"],
            &[A::Is("strides", &[2])],
        )],
        &[tensor("w3", &[2, 1, 3], &seq(6, 0.1), true)],
        &[None, Some(1), Some(8)],
    );
    assert!(e.contains("strided") && e.contains("stride"), "{e}");

    // Tensor data kept in another file.
    let mut ext = tensor("w", &[4, 2], &[], true);
    int(14, 1, &mut ext);
    let e = error_of(
        &[node("MatMul", "fc", &["x", "w"], &["y"], &[])],
        &[ext],
        &[None, Some(4)],
    );
    assert!(e.contains("fc") && e.contains("external"), "{e}");

    assert!(onnx::read(b"").is_err());
    let st = onnx::read(&fixture("mlp.safetensors")).unwrap_err();
    assert!(format!("{st:#}").contains("ONNX"), "{st:#}");
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Truncations, byte flips and overwrites of `file`: `read` must return, never panic.
fn garble(file: &[u8], truncations: usize, flips: usize, rng: &mut Rng) {
    let n = file.len();
    let mut cuts: Vec<usize> = (0..n.min(64)).collect();
    cuts.extend((0..truncations).map(|_| rng.below(n)));
    cuts.extend(n.saturating_sub(64)..n); // the trailing opset_import of the fixtures
    cuts.push(n / 2);
    for c in cuts {
        assert!(onnx::read(&file[..c]).is_err(), "truncated at {c} of {n}");
    }
    let mut bad = file.to_vec();
    for i in 0..flips {
        let at = rng.below(n);
        let old = bad[at];
        bad[at] = match i % 3 {
            0 => old ^ (1 << rng.below(8)),
            1 => 0xff,
            _ => rng.next() as u8,
        };
        let _ = onnx::read(&bad);
        if i % 2 == 0 {
            bad[at] = old; // sometimes keep the damage, sometimes accumulate it
        }
    }
    let mut junk = vec![0u8; 4096];
    for _ in 0..20 {
        junk.iter_mut().for_each(|b| *b = rng.next() as u8);
        let _ = onnx::read(&junk);
    }
}

#[test]
fn garbled_files_are_errors_not_panics() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for name in ["mlp.onnx", "cnn.onnx"] {
        garble(&fixture(name), 100, 300, &mut rng);
    }
    for (file, _) in [torch_style(), channels_first_style()] {
        // Every prefix and every single-byte change of the small synthetic files.
        for c in 0..file.len() {
            assert!(onnx::read(&file[..c]).is_err(), "truncated at {c}");
        }
        let mut bad = file.clone();
        for at in 0..file.len() {
            for v in [0u8, 0x7f, 0x80, 0xff, file[at] ^ 1] {
                bad[at] = v;
                let _ = onnx::read(&bad);
            }
            bad[at] = file[at];
        }
    }
}
