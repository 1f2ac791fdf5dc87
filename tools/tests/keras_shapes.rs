//! Shaped inputs: models whose input is (1, 1024), (1024, 1), (32, 32) or (32, 32, 1) instead of
//! the flat (1024), read from `.keras`, `.h5` and `.onnx` (`tests/fixtures/nn/shapes/`, written
//! by `tools/scripts/nn_reference.py --shapes`), lowered and run by both engines against Keras's
//! own outputs for the 64 reference grids. Among them the paper's CNN written the direct way,
//! `keras.Input((1, 1024))` straight into the channels_first Conv1D, also through
//! `trajguide convert`. Layers the core cannot run on a shaped activation are errors naming the
//! layer.

mod common;

use std::path::PathBuf;

use common::{scratch, trajguide};
use serde_json::Value;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{Activation, Model, fast, naive};
use trajguide_core::preprocess::Grid;
use trajguide_tools::model::keras::{read_h5, read_keras};
use trajguide_tools::model::source::{SourceLayer, SourceModel};
use trajguide_tools::model::{lower, onnx, safetensors};

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

fn nn_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/nn")
}

fn fixture(name: &str) -> Vec<u8> {
    let p = nn_dir().join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(name: &str) -> Value {
    serde_json::from_slice(&fixture(name)).unwrap()
}

/// Reads a model file by its extension.
fn read(file: &str) -> SourceModel {
    let bytes = fixture(&format!("shapes/{file}"));
    let read = match file.rsplit('.').next() {
        Some("keras") => read_keras(&bytes),
        Some("h5") => read_h5(&bytes),
        Some("onnx") => onnx::read(&bytes),
        _ => panic!("{file}: unknown kind"),
    };
    read.unwrap_or_else(|e| panic!("{file}: {e:#}"))
}

/// The 64 reference grids (`reference.json`'s inputs, row-major bits).
fn grids() -> Vec<Grid> {
    let reference = json("reference.json");
    let grids: Vec<Grid> = reference["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|bits| {
            let mut g = Grid::new(32, 32);
            for (i, c) in bits.as_str().unwrap().bytes().enumerate() {
                g.set_bit(i, c == b'1');
            }
            g
        })
        .collect();
    assert_eq!(grids.len(), 64);
    grids
}

fn outputs(v: &Value) -> Vec<[f32; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|y| {
            let y = y.as_array().unwrap();
            [y[0].as_f64().unwrap() as f32, y[1].as_f64().unwrap() as f32]
        })
        .collect()
}

/// The largest difference between `model`'s outputs and Keras's `want`, on the naive engine and
/// on the fast one (`None` if it does not take the model).
fn worst_difference(model: &Model<'_>, grids: &[Grid], want: &[[f32; 2]]) -> (f32, Option<f32>) {
    let mut ns = vec![0f32; naive::scratch_len(model)];
    let mut fs = vec![0f32; fast::scratch_len(model).unwrap_or(0)];
    let mut engine = fast::Engine::new(model, &mut fs).ok();
    let (mut worst_naive, mut worst_fast) = (0f32, 0f32);
    for (grid, want) in grids.iter().zip(want) {
        let (mut a, mut b) = ([0f32; 2], [0f32; 2]);
        naive::run(model, grid, &mut ns, &mut a).unwrap();
        if let Some(e) = engine.as_mut() {
            e.run(grid, &mut b).unwrap();
        }
        for k in 0..2 {
            worst_naive = worst_naive.max((a[k] - want[k]).abs());
            worst_fast = worst_fast.max((b[k] - want[k]).abs());
        }
    }
    (worst_naive, engine.map(|_| worst_fast))
}

#[test]
fn every_shape_and_format_matches_keras() {
    let reference = json("shapes/reference.json");
    let models = reference["models"].as_object().unwrap();
    let grids = grids();
    let mut shapes = Vec::new();
    let mut files = 0;
    // Files the fast engine does not take: its convolution head is Conv1d → MaxPoolRows → Dense,
    // which a channels-last Conv1D on (1024, 1) cannot be followed by.
    let mut slow = Vec::new();
    for (name, m) in models {
        shapes.push(m["input_shape"].to_string());
        let want = outputs(&m["outputs"]);
        for file in m["files"].as_array().unwrap() {
            let file = file.as_str().unwrap();
            let source = read(file);
            assert_eq!(source.inputs, 1024, "{file}: inputs");
            assert_eq!(
                source.keras_parameters() as u64,
                m["params"].as_u64().unwrap(),
                "{file}: Keras parameter count\n{}",
                source.table()
            );
            let layers = lower::lower(&source).unwrap_or_else(|e| panic!("{file}: {e:#}"));
            let tgm = lower::encode(&layers, source.inputs, SETTINGS, "", name).unwrap();
            let model = Model::parse(&tgm).unwrap();
            let (naive, fast) = worst_difference(&model, &grids, &want);
            assert!(
                naive <= 1e-5,
                "{file}: naive engine differs from Keras by {naive}"
            );
            match fast {
                Some(fast) => assert!(fast <= 1e-5, "{file}: fast engine differs by {fast}"),
                None => slow.push(file.to_owned()),
            }
            files += 1;
        }
    }
    shapes.sort();
    shapes.dedup();
    assert_eq!(shapes, ["[1,1024]", "[1024,1]", "[32,32,1]", "[32,32]"]);
    assert_eq!(
        files,
        2 + 3 * 6,
        "cnn_1x1024 (.keras, .h5) and six small models"
    );
    slow.sort();
    assert_eq!(
        slow,
        [
            "conv_cl_1024x1.h5",
            "conv_cl_1024x1.keras",
            "conv_cl_1024x1.onnx"
        ]
    );
}

/// The direct way of writing the paper's CNN reads to exactly the model of `cnn.safetensors`
/// (whose Keras model reshapes a (1024) input to (1, 1024) first): same layers, names and
/// weights bit for bit, the input's shape becoming the leading Reshape.
#[test]
fn the_paper_cnn_with_a_1x1024_input_is_the_paper_cnn() {
    let want = safetensors::read(&fixture("cnn.safetensors")).unwrap();
    assert_eq!(want.layers[0], SourceLayer::Reshape { shape: (1, 1024) });
    for file in ["cnn_1x1024.keras", "cnn_1x1024.h5"] {
        let got = read(file);
        assert_eq!(got, want, "{file}");
        assert_eq!(got.keras_parameters(), 265_519, "{file}");
    }
    // And Keras computes the same outputs for both spellings, up to XLA's float noise between
    // the two generating runs (within one run they are equal: `checks` in the reference).
    let shaped = json("shapes/reference.json");
    let direct = outputs(&shaped["models"]["cnn_1x1024"]["outputs"]);
    let flat = outputs(&json("reference.json")["cnn"]);
    assert_eq!(shaped["checks"]["cnn_1x1024_vs_cnn_max_abs_diff"], 0.0);
    for (a, b) in direct.iter().zip(&flat) {
        let close = (a[0] - b[0]).abs() <= 1e-5 && (a[1] - b[1]).abs() <= 1e-5;
        assert!(close, "{a:?} vs {b:?}");
    }
}

#[test]
fn convert_accepts_the_cnn_with_a_1x1024_input() {
    let d = scratch("shapes");
    let want = outputs(&json("shapes/reference.json")["models"]["cnn_1x1024"]["outputs"]);
    let grids = grids();
    for ext in ["keras", "h5"] {
        let src = nn_dir().join(format!("shapes/cnn_1x1024.{ext}"));
        let out = format!("cnn_{ext}.tgm");
        let o = trajguide(
            &[
                "convert",
                "--input",
                src.to_str().unwrap(),
                "--output",
                &out,
            ],
            &d,
        );
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{ext}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(text.contains("265519"), "{ext}: parameter count: {text}");
        let file = std::fs::read(d.join(&out)).unwrap();
        let model = Model::parse(&file).unwrap();
        let (naive, fast) = worst_difference(&model, &grids, &want);
        let fast = fast.expect("the fast engine takes the paper's CNN");
        assert!(naive <= 1e-5 && fast <= 1e-5, "{ext}: {naive} {fast}");
    }
}

/// A channels-last Conv1D on (1024, 1) reads and lowers (and the naive engine matches Keras on
/// it, above), but the fast engine, which the robot runs, takes a convolution only as
/// Conv1D → MaxPooling1D → Dense: `convert` refuses it in one line and writes nothing.
#[test]
fn convert_refuses_what_the_fast_engine_cannot_run() {
    let d = scratch("shapes-cl");
    let src = nn_dir().join("shapes/conv_cl_1024x1.keras");
    let o = trajguide(
        &[
            "convert",
            "--input",
            src.to_str().unwrap(),
            "--output",
            "cl.tgm",
        ],
        &d,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("not supported by the fast engine"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!d.join("cl.tgm").exists());
}

fn dense(inputs: usize, outputs: usize) -> SourceLayer {
    SourceLayer::Dense {
        name: "fc".into(),
        inputs,
        outputs,
        kernel: vec![0.5; inputs * outputs],
        bias: vec![0.0; outputs],
        activation: Activation::Linear,
    }
}

fn conv(size: usize, filters: usize, channels_first: bool) -> SourceLayer {
    SourceLayer::Conv1d {
        name: "conv".into(),
        size,
        channels: 1,
        filters,
        kernel: vec![0.5; size * filters],
        bias: vec![0.0; filters],
        activation: Activation::Relu,
        channels_first,
    }
}

fn lower_error(layers: Vec<SourceLayer>) -> String {
    let m = SourceModel {
        inputs: 1024,
        layers,
    };
    format!("{:#}", lower::lower(&m).unwrap_err())
}

/// What the core cannot compute on a shaped activation is refused, naming the layer: it holds
/// the grid as one row, so a Dense or pooling over (32, 32) rows, and anything but Flatten and
/// Dense after a channels-last Conv1D on (1024, 1), would compute something else.
#[test]
fn layers_the_core_cannot_run_on_a_shaped_input_are_errors() {
    let reshape = |r, c| SourceLayer::Reshape { shape: (r, c) };
    let e = lower_error(vec![reshape(32, 32), dense(32, 2)]);
    assert!(e.contains("layer 1") && e.contains("(32, 32)"), "{e}");
    let e = lower_error(vec![reshape(32, 32), SourceLayer::MaxPool { pool: 2 }]);
    assert!(e.contains("layer 1") && e.contains("MaxPooling1D"), "{e}");
    let e = lower_error(vec![
        reshape(1024, 1),
        conv(5, 2, false),
        SourceLayer::MaxPool { pool: 2 },
    ]);
    assert!(
        e.contains("layer 2") && e.contains("Flatten and Dense"),
        "{e}"
    );
    let e = lower_error(vec![
        reshape(1024, 1),
        conv(5, 2, false),
        SourceLayer::Flatten,
    ]);
    assert!(e.contains("channels-last Conv1D"), "{e}");
    let e = lower_error(vec![reshape(32, 32), reshape(2, 100)]);
    assert!(e.contains("layer 1") && e.contains("cannot reshape"), "{e}");
    // A channels-first Conv1D needs its (1, n) input.
    let e = lower_error(vec![reshape(32, 32), conv(3, 2, true)]);
    assert!(e.contains("layer 1") && e.contains("Conv1D"), "{e}");
}

/// The channels-last Conv1D on (1024, 1) computes the channels-first one's numbers, transposed:
/// lowered, the Flatten + Dense after it take its outputs in the other order, and the result is
/// the channels-first model with the Dense rows permuted.
#[test]
fn a_channels_last_conv_on_1024x1_permutes_the_next_dense() {
    let (steps, filters, outputs) = (1020, 2, 2);
    let kernel: Vec<f32> = (0..steps * filters * outputs).map(|i| i as f32).collect();
    let head = |first| SourceLayer::Dense {
        name: "fc".into(),
        inputs: steps * filters,
        outputs,
        kernel: if first {
            kernel.clone()
        } else {
            let mut k = vec![0.0; kernel.len()];
            for s in 0..steps {
                for f in 0..filters {
                    for o in 0..outputs {
                        k[(f * steps + s) * outputs + o] = kernel[(s * filters + f) * outputs + o];
                    }
                }
            }
            k
        },
        bias: vec![0.0; outputs],
        activation: Activation::Linear,
    };
    let last = SourceModel {
        inputs: 1024,
        layers: vec![
            SourceLayer::Reshape { shape: (1024, 1) },
            conv(5, filters, false),
            SourceLayer::Flatten,
            head(true),
        ],
    };
    let first = SourceModel {
        inputs: 1024,
        layers: vec![conv(5, filters, true), SourceLayer::Flatten, head(false)],
    };
    assert_eq!(lower::lower(&last).unwrap(), lower::lower(&first).unwrap());
}
