//! Inference against Keras: the paper's two exact architectures (weights from
//! `tools/scripts/nn_reference.py`, exported in trajguide's safetensors scheme) converted to
//! `.tgm` and run by both engines, compared with Keras's own outputs; plus property tests of
//! the fast engine against the naive one, and of the model parser against corrupted files.

use proptest::prelude::*;
use trajguide_core::nn::format::{self, Header, LayerSpec, PreprocessSettings};
use trajguide_core::nn::{Activation, LayerKind, Model, NnError, fast, naive};
use trajguide_core::preprocess::Grid;
use trajguide_tests::{fixtures, json};
use trajguide_tools::model::{lower, safetensors};

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

fn convert(name: &str) -> Vec<u8> {
    let bytes = std::fs::read(fixtures().join(format!("nn/{name}.safetensors"))).unwrap();
    let source = safetensors::read(&bytes).unwrap();
    let expected = if name == "mlp" { 409_102 } else { 265_519 };
    assert_eq!(
        source.keras_parameters(),
        expected,
        "{name}: Keras parameter count"
    );
    let layers = lower::lower(&source).unwrap();
    lower::encode(&layers, source.inputs, SETTINGS, "rr_line", "test").unwrap()
}

fn grid_of(bits: &str) -> Grid {
    let mut g = Grid::new(32, 32);
    for (i, c) in bits.bytes().enumerate() {
        g.set_bit(i, c == b'1');
    }
    g
}

fn check_against_keras(name: &str) {
    let file = convert(name);
    let model = Model::parse(&file).unwrap();
    let reference = json("nn/reference.json");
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
    check_against_keras("mlp");
}

#[test]
fn cnn_matches_keras() {
    check_against_keras("cnn");
}

#[test]
fn paper_scratch_constants_match_the_plans() {
    for (name, want) in [
        ("mlp", fast::PAPER_MLP_SCRATCH),
        ("cnn", fast::PAPER_CNN_SCRATCH),
    ] {
        let file = convert(name);
        let model = Model::parse(&file).unwrap();
        assert_eq!(fast::scratch_len(&model).unwrap(), want, "{name}");
    }
}

#[test]
fn preprocessing_mismatch_is_refused_and_the_tree_is_not_checked() {
    use trajguide_core::nn::format::Setting;
    let file = convert("mlp");
    let model = Model::parse(&file).unwrap();
    let ok = trajguide_core::Config::new();
    assert_eq!(model.check_preprocess(&ok), Ok(()));
    let bad = |c: trajguide_core::Config| match model.check_preprocess(&c).unwrap_err() {
        NnError::PreprocessMismatch { setting, .. } => setting,
        e => panic!("{e}"),
    };
    assert_eq!(bad(ok.with_threshold(100)), Setting::Threshold);
    assert_eq!(bad(ok.with_grid(16, 16)), Setting::Grid);
    assert_eq!(
        bad(ok.with_blur(trajguide_core::preprocess::Blur::K3)),
        Setting::Blur
    );
    let roi = trajguide_core::Roi {
        x: 0,
        y: 100,
        width: 640,
        height: 380,
    };
    assert_eq!(bad(ok.with_roi(Some(roi))), Setting::Roi);
    // The message names both values.
    let e = model.check_preprocess(&ok.with_roi(Some(roi))).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the model was trained with region of interest whole frame but the pipeline uses \
         region of interest 0,100,640,380"
    );
    let e = model.check_preprocess(&ok.with_threshold(100)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the model was trained with threshold 127 but the pipeline uses threshold 100"
    );
}

/// A model written with a region of interest records it (format version 2) and refuses a
/// pipeline without it; a version 1 file (no region field) still loads as "whole frame".
#[test]
fn the_region_of_interest_is_recorded_and_version_1_files_still_load() {
    let roi = trajguide_core::Roi {
        x: 10,
        y: 120,
        width: 600,
        height: 360,
    };
    let settings = PreprocessSettings {
        roi: Some(roi),
        ..SETTINGS
    };
    let (w, b) = (vec![0.5f32; 1024 * 2], vec![0.0f32; 2]);
    let layers = [LayerSpec {
        kind: trajguide_core::nn::LayerKind::Dense {
            inputs: 1024,
            outputs: 2,
        },
        activation: trajguide_core::nn::Activation::Linear,
        kernel: &w,
        bias: &b,
        quant: None,
    }];
    let header = Header {
        input: (1, 1024),
        preprocess: settings,
        tree: "blue",
        provenance: "test",
        int8: false,
    };
    let mut out = vec![0u8; format::encoded_len(&header, &layers)];
    let n = format::encode(&header, &layers, &mut out).unwrap();
    let model = Model::parse(&out[..n]).unwrap();
    assert_eq!(model.preprocess().roi, Some(roi));
    assert_eq!(u16::from_le_bytes([out[8], out[9]]), 2);
    let config = trajguide_core::Config::new().with_roi(Some(roi));
    assert_eq!(model.check_preprocess(&config), Ok(()));
    assert!(
        model
            .check_preprocess(&trajguide_core::Config::new())
            .is_err()
    );
    // The CNN shipped until 2026-12-17, a version 1 file (written before the region of interest
    // was recorded): the whole frame. The shipped models are version 2 files since their
    // retraining.
    let file = include_bytes!("../fixtures/nn/cnn_v1_i8.tgm");
    assert_eq!(u16::from_le_bytes([file[8], file[9]]), 1);
    let m = Model::parse(file).unwrap();
    assert_eq!(m.preprocess().roi, None);
    assert_eq!(m.check_preprocess(&trajguide_core::Config::new()), Ok(()));
}

/// A random small model: either MLP-like (Dense stack) or CNN-like (Conv1d, pool, Dense,
/// optional per-row Dense, Flatten, Dense).
fn small_model(seed: u64, cnn: bool, n: usize) -> Vec<u8> {
    let mut s = seed | 1;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        ((s >> 11) as f64 / (1u64 << 53) as f64) as f32 * 2.0 - 1.0
    };
    let acts = [Activation::Linear, Activation::Relu, Activation::Softsign];
    let mut specs: Vec<(LayerKind, Activation, Vec<f32>, Vec<f32>)> = Vec::new();
    let dense = |i: usize, o: usize, a: Activation, rnd: &mut dyn FnMut() -> f32| {
        (
            LayerKind::Dense {
                inputs: i as u32,
                outputs: o as u32,
            },
            a,
            (0..i * o).map(|_| rnd() * 0.3).collect(),
            (0..o).map(|_| rnd() * 0.1).collect(),
        )
    };
    if cnn {
        let (k, f, pool) = (
            1 + (seed % 3) as usize,
            6 + (seed % 5) as usize,
            2 + (seed % 2) as usize,
        );
        specs.push((
            LayerKind::Conv1d {
                kernel: k as u32,
                filters: f as u32,
            },
            Activation::Softsign,
            (0..k * f).map(|_| rnd()).collect(),
            (0..f).map(|_| rnd() * 0.1).collect(),
        ));
        specs.push((
            LayerKind::MaxPoolRows { pool: pool as u32 },
            Activation::Linear,
            vec![],
            vec![],
        ));
        let (rows, len) = (f / pool, n - k + 1);
        let h = 5 + (seed % 4) as usize;
        specs.push(dense(
            len,
            h,
            if seed.is_multiple_of(2) {
                Activation::Linear
            } else {
                Activation::Relu
            },
            &mut rnd,
        ));
        let h2 = 3 + (seed % 3) as usize;
        specs.push(dense(h, h2, Activation::Softsign, &mut rnd));
        specs.push((LayerKind::Flatten, Activation::Linear, vec![], vec![]));
        specs.push(dense(rows * h2, 2, Activation::Linear, &mut rnd));
    } else {
        let (h1, h2) = (4 + (seed % 7) as usize, 3 + (seed % 5) as usize);
        specs.push(dense(n, h1, acts[(seed % 3) as usize], &mut rnd));
        specs.push(dense(h1, h2, acts[((seed / 3) % 3) as usize], &mut rnd));
        specs.push(dense(h2, 2, Activation::Linear, &mut rnd));
    }
    let layers: Vec<LayerSpec<'_>> = specs
        .iter()
        .map(|(k, a, w, b)| LayerSpec {
            kind: *k,
            activation: *a,
            kernel: w,
            bias: b,
            quant: None,
        })
        .collect();
    let header = Header {
        input: (1, n as u16),
        preprocess: SETTINGS,
        tree: "t",
        provenance: "p",
        int8: false,
    };
    let mut buf = vec![0u8; format::encoded_len(&header, &layers)];
    format::encode(&header, &layers, &mut buf).unwrap();
    buf
}

fn random_grid(n: usize, seed: u64, density: u64) -> Grid {
    let mut g = Grid::new(n.min(64), n.div_ceil(64).max(1));
    let mut s = seed | 1;
    for i in 0..n {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        g.set_bit(i, s % 100 < density);
    }
    g
}

proptest! {
    // TG_FUZZ_CASES=100000 for a long run of the corrupted-file property.
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("TG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(200)
    ))]

    #[test]
    fn fast_engine_equals_naive(seed in any::<u64>(), cnn in any::<bool>(), grid_seed in any::<u64>(), density in 0u64..=100) {
        let n = 64;
        let file = small_model(seed, cnn, n);
        let model = Model::parse(&file).unwrap();
        let grid = random_grid(n, grid_seed, density);
        let mut ns = vec![0f32; naive::scratch_len(&model)];
        let mut fs = vec![0f32; fast::scratch_len(&model).unwrap()];
        let (mut a, mut b) = ([0f32; 2], [0f32; 2]);
        naive::run(&model, &grid, &mut ns, &mut a).unwrap();
        fast::Engine::new(&model, &mut fs).unwrap().run(&grid, &mut b).unwrap();
        for k in 0..2 {
            prop_assert!((a[k] - b[k]).abs() <= 1e-4, "{a:?} vs {b:?}");
        }
    }

    /// Corrupted model files: an error naming the problem, or (when a corruption still makes a
    /// consistent file) a model both engines run — never a panic. The CRC is recomputed after
    /// the edits so that the structural checks behind it are exercised too.
    #[test]
    fn corrupted_files_never_panic(seed in any::<u64>(), cnn in any::<bool>(),
                                   edits in prop::collection::vec((any::<usize>(), any::<u8>()), 1..6),
                                   fix_crc in any::<bool>(), cut in prop::option::of(any::<usize>())) {
        let mut file = small_model(seed, cnn, 64);
        let body = file.len() - 4;
        for (at, v) in edits {
            // Mostly in the header and layer table, where the structure lives.
            let at = if at % 4 == 0 { at % body } else { at % 200.min(body) };
            file[at] = v;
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
                let grid = random_grid(model.inputs().min(4096), seed, 20);
                if grid.len() == model.inputs() && naive::scratch_len(&model) < 1 << 22 {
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

#[test]
fn parse_errors_name_the_problem() {
    let good = small_model(5, true, 64);
    assert!(Model::parse(&good).is_ok());
    let mut bad_magic = good.clone();
    bad_magic[0] = b'X';
    assert_eq!(Model::parse(&bad_magic).unwrap_err(), NnError::BadMagic);
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    assert!(matches!(
        Model::parse(&flipped).unwrap_err(),
        NnError::ChecksumMismatch { .. }
    ));
    assert!(matches!(
        Model::parse(&good[..good.len() - 1]).unwrap_err(),
        NnError::Truncated { .. }
    ));
    assert!(matches!(
        Model::parse(&good[..10]).unwrap_err(),
        NnError::Truncated { .. }
    ));
    let mut version = good.clone();
    version[8] = 9;
    assert_eq!(
        Model::parse(&version).unwrap_err(),
        NnError::UnsupportedVersion(9)
    );
    let model = Model::parse(&good).unwrap();
    let mut small = vec![0f32; 3];
    assert!(matches!(
        fast::Engine::new(&model, &mut small),
        Err(NnError::ScratchTooSmall { .. })
    ));
    let g = Grid::new(8, 4);
    let mut ns = vec![0f32; naive::scratch_len(&model)];
    assert_eq!(
        naive::run(&model, &g, &mut ns, &mut [0.0; 2]),
        Err(NnError::WrongIo {
            inputs: 64,
            given: 32
        })
    );
}
