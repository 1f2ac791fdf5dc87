//! The trainer: a trained network, written in trajguide's safetensors scheme and converted to a
//! `.tgm`, gives the same outputs in the core engine as in candle (so the architecture, the
//! layouts and the BatchNorm statistics are what the converter and the engines assume); a seed
//! repeats a run exactly; training lowers the loss; bad options are errors.

use std::path::PathBuf;

use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{Model, fast};
use trajguide_core::preprocess::Grid;
use trajguide_tools::data::{self, Rows};
use trajguide_tools::model::{lower, safetensors};
use trajguide_tools::train::{self, Arch};

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

fn rows() -> Rows {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/nn/data_small.csv");
    data::read(&p, 1024).unwrap()
}

fn options(arch: Arch, epochs: usize, seed: u64) -> train::Options {
    train::Options {
        arch,
        data: PathBuf::new(),
        epochs,
        batch: 32,
        lr: 1e-3,
        seed,
        mirror: false,
        split: [72, 20, 8],
        patience: 100,
        max_rows: None,
        output: PathBuf::new(),
        resume: false,
        skip_empty: false,
        cosine: false,
    }
}

fn fit(arch: Arch, epochs: usize, seed: u64) -> (train::Trained, Rows) {
    let (tr, te, va) = rows().split([72, 20, 8], seed).unwrap();
    let t = train::fit(
        &options(arch, epochs, seed),
        &tr,
        &va,
        &te,
        |_, _, _| {},
        |_, _| {},
    )
    .unwrap();
    (t, te)
}

fn grid(row: &[u8]) -> Grid {
    let mut g = Grid::new(32, 32);
    for (i, &b) in row.iter().enumerate() {
        g.set_bit(i, b == 1);
    }
    g
}

fn converted_agrees(arch: Arch, epochs: usize) {
    let (mut t, test) = fit(arch, epochs, 3);
    let bytes = train::safetensors_bytes(&t.net, "test", None).unwrap();
    let source = safetensors::read(&bytes).unwrap();
    assert_eq!(
        source.keras_parameters(),
        match arch {
            Arch::Mlp => 409_102,
            Arch::Cnn => 265_519,
        }
    );
    let layers = lower::lower(&source).unwrap();
    let file = lower::encode(&layers, 1024, SETTINGS, "", "test").unwrap();
    let model = Model::parse(&file).unwrap();
    let mut scratch = vec![0f32; fast::scratch_len(&model).unwrap()];
    let mut engine = fast::Engine::new(&model, &mut scratch).unwrap();
    let candle = train::predict(&mut t.net, &test).unwrap();
    let mut worst = 0f32;
    let mut out = [0f32; 2];
    for (i, want) in candle.iter().enumerate() {
        engine.run(&grid(test.row(i)), &mut out).unwrap();
        for k in 0..2 {
            worst = worst.max((out[k] - want[k]).abs());
        }
    }
    // The outputs must have moved away from the initial ones for the comparison to mean much.
    let spread = candle.iter().map(|p| p[1]).fold(f32::MIN, f32::max)
        - candle.iter().map(|p| p[1]).fold(f32::MAX, f32::min);
    assert!(spread > 0.05, "{arch:?}: outputs hardly vary ({spread})");
    assert!(
        worst < 1e-4,
        "{arch:?}: converted model differs from candle by {worst}"
    );
}

#[test]
fn trained_mlp_converts_to_the_same_function() {
    converted_agrees(Arch::Mlp, 3);
}

#[test]
fn trained_cnn_converts_to_the_same_function() {
    converted_agrees(Arch::Cnn, 1);
}

#[test]
fn a_seed_repeats_a_run_and_another_seed_does_not() {
    // (The tensors, not the file bytes: safetensors writes its metadata map in hash order.)
    let weights = |seed| fit(Arch::Mlp, 1, seed).0.net.named_tensors().unwrap().0;
    let (a, b, c) = (weights(7), weights(7), weights(8));
    assert!(a == b, "same seed, different weights");
    assert!(a != c, "different seeds, same weights");
}

#[test]
fn training_lowers_the_training_loss() {
    // 144 rows are too few to generalise from (the end-to-end test in `tests` checks that on
    // simulator data); they are enough to see that the optimiser descends.
    let (t, _) = fit(Arch::Mlp, 8, 1);
    let losses: Vec<f64> = t.history.iter().map(|e| e.train_loss).collect();
    assert!(
        losses[7] < 0.5 * losses[0],
        "training loss does not fall: {losses:?}"
    );
    assert!(t.test.rows > 0);
}

#[test]
fn bad_options_are_errors() {
    let r = rows();
    let (tr, te, va) = r.split([72, 20, 8], 1).unwrap();
    let mut o = options(Arch::Mlp, 1, 1);
    o.batch = 0;
    let e = train::fit(&o, &tr, &va, &te, |_, _, _| {}, |_, _| {}).err();
    assert!(e.unwrap().to_string().contains("--batch"));
    let e = train::fit(
        &options(Arch::Mlp, 1, 1),
        &tr,
        &Rows::default(),
        &te,
        |_, _, _| {},
        |_, _| {},
    )
    .err();
    assert!(e.unwrap().to_string().contains("too few rows"));
    assert!(train::parse_split("72/20").is_err());
    assert_eq!(train::parse_split("80/10/10").unwrap(), [80, 10, 10]);
}

/// The tensors of a safetensors file, by name.
fn tensors(path: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = ::safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut v: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.data().to_vec()))
        .collect();
    v.sort();
    v
}

/// `train` killed after an epoch and run again with `--resume` ends with the same model, bit
/// for bit, as a run that was never stopped.
#[test]
fn a_killed_run_resumes_to_the_same_model() {
    use std::process::{Command, Stdio};
    let dir = std::env::temp_dir().join(format!("tg-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let data =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/nn/data_small.csv");
    // `--epochs 8` unless `extra` gives its own.
    let train = |out: &str, extra: &[&str]| {
        let epochs = if extra.contains(&"--epochs") {
            &[][..]
        } else {
            &["--epochs", "8"][..]
        };
        let mut c = Command::new(env!("CARGO_BIN_EXE_trajguide"));
        c.args(["train", "--data"])
            .arg(&data)
            .args(epochs)
            .args(["--patience", "100", "--batch", "4", "--lr", "3e-4"])
            .args(["--seed", "3"])
            .args(["--output", out])
            .args(extra)
            .current_dir(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        c
    };
    let whole = train("whole.safetensors", &[]).status().unwrap();
    assert!(whole.success());
    assert!(
        !dir.join("whole.checkpoint").exists(),
        "a finished run keeps its checkpoint"
    );
    // The model kept is the best epoch's: it must come after the kill for the test to mean
    // anything (here the last).
    let metrics = std::fs::read_to_string(dir.join("whole.metrics.json")).unwrap();
    assert!(metrics.contains("\"best_epoch\": 8"), "{metrics}");

    let mut child = train("cut.safetensors", &[]).spawn().unwrap();
    let checkpoint = dir.join("cut.checkpoint");
    let start = std::time::Instant::now();
    while !checkpoint.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before the first checkpoint"
        );
        assert!(start.elapsed().as_secs() < 60, "no checkpoint after 60 s");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !dir.join("cut.safetensors").exists(),
        "killed after it finished: no test"
    );
    let again = train("cut.safetensors", &[]).output().unwrap();
    assert!(
        !again.status.success(),
        "a second run over a checkpoint must ask for --resume"
    );
    // Finished where it was cut: no more epochs, the best epoch's model is written (on a copy
    // of the checkpoint, which a finished run removes; the whole resume below needs it).
    let kept = dir.join("cut.checkpoint.kept");
    std::fs::copy(&checkpoint, &kept).unwrap();
    let early = train("cut.safetensors", &["--resume", "--epochs", "1"])
        .output()
        .unwrap();
    assert!(early.status.success());
    let early_metrics = std::fs::read_to_string(dir.join("cut.metrics.json")).unwrap();
    let done: serde_json::Value = serde_json::from_str(&early_metrics).unwrap();
    let epochs = done["epochs"].as_u64().unwrap();
    assert!((1..8).contains(&epochs), "{early_metrics}");
    assert!(
        done["best_epoch"].as_u64().unwrap() <= epochs,
        "{early_metrics}"
    );
    assert!(!checkpoint.exists(), "a finished run keeps its checkpoint");
    // Its epochs are the whole run's, bit for bit.
    let whole_metrics: serde_json::Value = serde_json::from_str(&metrics).unwrap();
    // Each epoch's row of the loss CSV without its last column.
    let epochs_of = |m: &str| -> Vec<String> {
        std::fs::read_to_string(dir.join(m))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.rsplit_once(',').unwrap().0.to_owned())
            .collect()
    };
    let (cut_lines, whole_lines) = (epochs_of("cut.loss.csv"), epochs_of("whole.loss.csv"));
    assert_eq!(
        cut_lines[..],
        whole_lines[..cut_lines.len()],
        "{whole_metrics}"
    );
    std::fs::rename(&kept, &checkpoint).unwrap();
    let resumed = train("cut.safetensors", &["--resume"]).status().unwrap();
    assert!(resumed.success());
    let (cut, whole) = (
        tensors(&dir.join("cut.safetensors")),
        tensors(&dir.join("whole.safetensors")),
    );
    let differ: Vec<&str> = cut
        .iter()
        .zip(&whole)
        .filter(|(a, b)| a != b)
        .map(|(a, _)| a.0.as_str())
        .collect();
    assert!(
        differ.is_empty() && cut.len() == whole.len(),
        "tensors differ: {differ:?}"
    );
    assert!(!checkpoint.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--cosine`: the rate follows the half cosine (the first epoch at `--lr`, half at mid-run),
/// and it reaches the optimiser: the first epoch is the constant-rate run's, bit for bit, and
/// the later ones differ.
#[test]
fn the_cosine_schedule_lowers_the_rate_the_optimiser_uses() {
    let mut o = options(Arch::Mlp, 4, 5);
    o.cosine = true;
    let rates: Vec<f64> = (0..4).map(|e| train::lr_at(&o, e)).collect();
    let want = [
        1e-3,
        1e-3 * (1.0 + 0.5f64.sqrt()) / 2.0,
        0.5e-3,
        1e-3 * (1.0 - 0.5f64.sqrt()) / 2.0,
    ];
    for (got, want) in rates.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{rates:?}");
    }
    assert_eq!(train::lr_at(&options(Arch::Mlp, 4, 5), 3), 1e-3);
    let (tr, te, va) = rows().split([72, 20, 8], 5).unwrap();
    let run = |o: &train::Options| {
        train::fit(o, &tr, &va, &te, |_, _, _| {}, |_, _| {})
            .unwrap()
            .history
            .iter()
            .map(|e| e.train_loss)
            .collect::<Vec<_>>()
    };
    let (cosine, constant) = (run(&o), run(&options(Arch::Mlp, 4, 5)));
    assert_eq!(cosine[0], constant[0]);
    assert!(
        cosine[1..].iter().zip(&constant[1..]).all(|(a, b)| a != b),
        "{cosine:?} {constant:?}"
    );
}
