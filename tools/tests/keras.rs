//! The Keras readers against the fixtures: `.keras` and legacy `.h5` of both paper networks read
//! to the same source model as their trajguide safetensors twins, bit for bit; unsupported
//! configurations are errors naming the layer; garbled files are errors, never panics.

use std::io::{Cursor, Read, Write};
use std::path::{Path, PathBuf};

use trajguide_tools::model::keras::{read_h5, read_keras};
use trajguide_tools::model::safetensors;
use trajguide_tools::model::source::{SourceLayer, SourceModel};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

fn fixture(name: &str) -> Vec<u8> {
    let p: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/nn")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A layer without its name: kind, shapes and activation as text, weights as bit patterns.
fn anonymous(l: &SourceLayer) -> (String, Vec<Vec<u32>>) {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut l = l.clone();
    let weights = match &mut l {
        SourceLayer::Dense {
            name, kernel, bias, ..
        }
        | SourceLayer::Conv1d {
            name, kernel, bias, ..
        } => {
            name.clear();
            vec![bits(&std::mem::take(kernel)), bits(&std::mem::take(bias))]
        }
        SourceLayer::BatchNorm {
            name,
            gamma,
            beta,
            mean,
            variance,
            ..
        } => {
            name.clear();
            [gamma, beta, mean, variance]
                .into_iter()
                .map(|v| bits(&std::mem::take(v)))
                .collect()
        }
        _ => vec![],
    };
    (format!("{l:?}"), weights)
}

fn assert_same_model(got: &SourceModel, want: &SourceModel, what: &str) {
    assert_eq!(got.inputs, want.inputs, "{what}: inputs");
    assert_eq!(got.layers.len(), want.layers.len(), "{what}: layer count");
    for (i, (g, w)) in got.layers.iter().zip(&want.layers).enumerate() {
        let (g, w) = (anonymous(g), anonymous(w));
        assert_eq!(g.0, w.0, "{what}: layer {i}");
        assert_eq!(g.1.len(), w.1.len(), "{what}: layer {i} tensors");
        for (t, (a, b)) in g.1.iter().zip(&w.1).enumerate() {
            assert!(a == b, "{what}: layer {i} tensor {t} differs");
        }
    }
}

const MODELS: [(&str, usize); 2] = [("mlp", 409_102), ("cnn", 265_519)];

#[test]
fn keras_and_h5_match_safetensors_bit_for_bit() {
    for (model, params) in MODELS {
        let want = safetensors::read(&fixture(&format!("{model}.safetensors"))).unwrap();
        assert_eq!(want.keras_parameters(), params, "{model}.safetensors");
        let keras = read_keras(&fixture(&format!("{model}.keras")))
            .unwrap_or_else(|e| panic!("{model}.keras: {e:#}"));
        let h5 = read_h5(&fixture(&format!("{model}.h5")))
            .unwrap_or_else(|e| panic!("{model}.h5: {e:#}"));
        for (got, what) in [(&keras, "keras"), (&h5, "h5")] {
            let what = format!("{model}.{what}");
            assert_same_model(got, &want, &what);
            assert_eq!(got.keras_parameters(), params, "{what}");
            // The fixtures name the Keras layers as trajguide does, so the names agree too.
            assert_eq!(got, &want, "{what}: names");
        }
    }
}

#[test]
fn the_cnn_reads_as_the_paper_describes_it() {
    let m = read_keras(&fixture("cnn.keras")).unwrap();
    assert_eq!(m.inputs, 1024);
    let kinds: Vec<String> = m.layers.iter().map(SourceLayer::describe).collect();
    assert_eq!(
        kinds,
        [
            "Reshape (1, 1024)",
            "conv_0: Conv1D 307 x 3, softsign, channels_first",
            "Dropout 0.2",
            "MaxPooling1D 3",
            "dense_0: Dense 207, linear",
            "bn_0: BatchNormalization",
            "Dropout 0.1",
            "conv_1: Conv1D 100 x 1, softsign, channels_last",
            "dense_1: Dense 100, linear",
            "bn_1: BatchNormalization",
            "Dropout 0.2",
            "Dropout 0.2",
            "Flatten",
            "dense_2: Dense 2, linear",
        ]
    );
    let SourceLayer::BatchNorm { epsilon, .. } = &m.layers[5] else {
        panic!("not a BatchNorm")
    };
    assert_eq!(*epsilon, 1e-3);
}

/// The entries of a zip archive, in order.
fn unzip(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut z = ZipArchive::new(Cursor::new(bytes)).unwrap();
    (0..z.len())
        .map(|i| {
            let mut f = z.by_index(i).unwrap();
            let mut data = Vec::new();
            f.read_to_end(&mut data).unwrap();
            (f.name().unwrap().into_owned(), data)
        })
        .collect()
}

fn rezip(entries: &[(String, Vec<u8>)], method: CompressionMethod) -> Vec<u8> {
    let mut z = ZipWriter::new(Cursor::new(Vec::new()));
    for (name, data) in entries {
        z.start_file(
            name,
            SimpleFileOptions::default().compression_method(method),
        )
        .unwrap();
        z.write_all(data).unwrap();
    }
    z.finish().unwrap().into_inner()
}

/// A `.keras` fixture with its `config.json` edited.
fn keras_with_config(model: &str, edit: impl Fn(String) -> String) -> Vec<u8> {
    let mut entries = unzip(&fixture(&format!("{model}.keras")));
    for (name, data) in &mut entries {
        if name == "config.json" {
            let text = String::from_utf8(std::mem::take(data)).unwrap();
            let edited = edit(text.clone());
            assert_ne!(edited, text, "the edit changed nothing");
            *data = edited.into_bytes();
        }
    }
    rezip(&entries, CompressionMethod::Stored)
}

#[test]
fn deflated_archives_read_too() {
    let entries = unzip(&fixture("mlp.keras"));
    let deflated = rezip(&entries, CompressionMethod::Deflated);
    assert!(deflated.len() < fixture("mlp.keras").len());
    assert_eq!(
        read_keras(&deflated).unwrap(),
        read_keras(&fixture("mlp.keras")).unwrap()
    );
}

fn error_of(r: anyhow::Result<SourceModel>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

#[test]
fn unsupported_configurations_are_errors_naming_the_layer() {
    let cases: [(&str, &str, &str, &[&str]); 8] = [
        (
            "mlp",
            "\"activation\": \"relu\"",
            "\"activation\": \"tanh\"",
            &["dense_0", "tanh"],
        ),
        (
            "cnn",
            "\"padding\": \"valid\"",
            "\"padding\": \"same\"",
            &["conv_0", "same"],
        ),
        (
            "cnn",
            "\"strides\": [1]",
            "\"strides\": [2]",
            &["conv_0", "strides"],
        ),
        (
            "cnn",
            "\"class_name\": \"Flatten\"",
            "\"class_name\": \"GRU\"",
            &["flatten_0", "GRU"],
        ),
        (
            "mlp",
            "\"units\": 300",
            "\"units\": 301",
            &["dense_0", "kernel", "301"],
        ),
        (
            "cnn",
            "\"strides\": [3], \"data_format\": \"channels_last\"",
            "\"strides\": [3], \"data_format\": \"channels_first\"",
            &["pool_0", "channels_first"],
        ),
        (
            "mlp",
            "\"center\": true",
            "\"center\": false",
            &["bn_0", "center"],
        ),
        (
            "mlp",
            "\"class_name\": \"Sequential\"",
            "\"class_name\": \"Functional\"",
            &["Functional"],
        ),
    ];
    for (model, from, to, needles) in cases {
        let bytes = keras_with_config(model, |c| c.replacen(from, to, 1));
        let e = error_of(read_keras(&bytes));
        for n in needles {
            assert!(e.contains(n), "{from} -> {to}: `{e}` lacks `{n}`");
        }
    }
    // A layer whose weights the file does not have: Keras looks them up by class and count.
    let bytes = keras_with_config("mlp", |c| {
        let mut v: serde_json::Value = serde_json::from_str(&c).unwrap();
        let layers = v["config"]["layers"].as_array_mut().unwrap();
        let mut extra = layers.last().unwrap().clone();
        extra["config"]["name"] = "dense_9".into();
        layers.push(extra);
        v.to_string()
    });
    let e = error_of(read_keras(&bytes));
    assert!(e.contains("dense_9") && e.contains("layers/dense_4"), "{e}");
    // Weights of another model: misshapen.
    let mut entries = unzip(&fixture("mlp.keras"));
    entries[2] = unzip(&fixture("cnn.keras")).swap_remove(2);
    assert_eq!(entries[2].0, "model.weights.h5");
    let e = error_of(read_keras(&rezip(&entries, CompressionMethod::Stored)));
    assert!(e.contains("dense_0") && e.contains("kernel"), "{e}");
    // In the legacy file the config is an attribute: same-length edits in place.
    let h5 = fixture("cnn.h5");
    for (from, to, needle) in [
        ("\"softsign\"", "\"softplus\"", "softplus"),
        ("\"channels_first\"", "\"channels_other\"", "channels_other"),
    ] {
        let at = find(&h5, from.as_bytes()).expect("the config holds the text");
        let mut bad = h5.clone();
        bad[at..at + to.len()].copy_from_slice(to.as_bytes());
        let e = error_of(read_h5(&bad));
        assert!(e.contains("conv_0") && e.contains(needle), "{e}");
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[test]
fn wrong_kinds_of_file_are_clear_errors() {
    let st = fixture("mlp.safetensors");
    assert!(error_of(read_keras(&st)).contains("not a .keras file"));
    assert!(error_of(read_h5(&st)).contains("not an HDF5 file"));
    assert!(error_of(read_keras(&fixture("mlp.h5"))).contains("not a .keras file"));
    assert!(error_of(read_h5(&fixture("mlp.keras"))).contains("HDF5"));
    // model.weights.h5 alone is HDF5 but has no architecture.
    let weights = unzip(&fixture("mlp.keras"))
        .into_iter()
        .find(|(n, _)| n == "model.weights.h5")
        .unwrap()
        .1;
    assert!(error_of(read_h5(&weights)).contains("model_config"));
    for bytes in [&b""[..], b"PK", b"\x89HDF\r\n\x1a\n"] {
        assert!(read_keras(bytes).is_err() && read_h5(bytes).is_err());
    }
}

/// A deterministic xorshift generator.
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

/// Offsets of HDF5 metadata in a file: around its structures' signatures and object headers.
fn metadata_spots(h5: &[u8]) -> Vec<usize> {
    let mut spots = vec![0];
    for sig in [&b"TREE"[..], b"HEAP", b"SNOD", b"GCOL", b"OHDR"] {
        let mut at = 0;
        while let Some(p) = find(&h5[at..], sig) {
            spots.push(at + p);
            at += p + 1;
        }
    }
    spots
}

/// Mutations of `bytes`: truncations, and bytes overwritten near metadata or anywhere.
fn garble(bytes: &[u8], rng: &mut Rng, rounds: usize) -> Vec<Vec<u8>> {
    let spots = metadata_spots(bytes);
    let mut out = Vec::new();
    for r in 0..rounds {
        let mut b = bytes.to_vec();
        match r % 4 {
            0 => b.truncate(rng.below(bytes.len())),
            1 | 2 => {
                for _ in 0..1 + rng.below(4) {
                    let at = (spots[rng.below(spots.len())] + rng.below(256)).min(b.len() - 1);
                    b[at] = rng.next() as u8;
                }
            }
            _ => {
                let at = rng.below(b.len());
                b[at] ^= 1 << rng.below(8);
            }
        }
        out.push(b);
    }
    out
}

#[test]
fn garbled_files_are_errors_not_panics() {
    let mut rng = Rng(0x5eed_cafe);
    for model in ["mlp", "cnn"] {
        // Legacy .h5: garbled as a whole.
        let h5 = fixture(&format!("{model}.h5"));
        for (i, bad) in garble(&h5, &mut rng, 400).into_iter().enumerate() {
            let r = std::panic::catch_unwind(|| read_h5(&bad).map(|_| ()));
            assert!(r.is_ok(), "{model}.h5 mutation {i} panicked");
        }
        // .keras: the zip garbled, then its config and its weights garbled inside a valid zip
        // (the zip CRC would otherwise catch most of them first).
        let keras = fixture(&format!("{model}.keras"));
        for (i, bad) in garble(&keras, &mut rng, 100).into_iter().enumerate() {
            let r = std::panic::catch_unwind(|| read_keras(&bad).map(|_| ()));
            assert!(r.is_ok(), "{model}.keras mutation {i} panicked");
        }
        let entries = unzip(&keras);
        for (k, (name, data)) in entries.iter().enumerate() {
            let rounds = if name.ends_with(".h5") { 300 } else { 100 };
            for (i, bad) in garble(data, &mut rng, rounds).into_iter().enumerate() {
                let mut e = entries.clone();
                e[k].1 = bad;
                let zipped = rezip(&e, CompressionMethod::Stored);
                let r = std::panic::catch_unwind(|| read_keras(&zipped).map(|_| ()));
                assert!(r.is_ok(), "{model}.keras {name} mutation {i} panicked");
            }
        }
    }
}
