//! The learning workflow's edges: shipped model names wherever a model is taken, `model eval
//! --json`, `train --skip-empty`, and a quiet single-frame `preprocess` unless `--show`.

mod common;

use common::{fixtures, scratch, stderr, trajguide};

fn ok(o: &std::process::Output) -> String {
    assert!(o.status.success(), "{}", stderr(o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Rows of a dataset CSV: pixels and (linear, angular).
fn rows(text: &str) -> Vec<(Vec<u8>, [f64; 2])> {
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let px = f[..1024].iter().map(|v| v.parse().unwrap()).collect();
            (px, [f[1024].parse().unwrap(), f[1025].parse().unwrap()])
        })
        .collect()
}

/// `model eval --json` holds the metrics of the model's own predictions (`model infer`),
/// computed here from the two CSVs; and a shipped name is a model to `infer` and `inspect`.
#[test]
fn eval_json_agrees_with_the_predictions_of_infer() {
    let d = scratch("wf-eval");
    let data = fixtures().join("nn/data_small.csv");
    let data = data.to_str().unwrap();
    let src = fixtures().join("nn/mlp.safetensors");
    ok(&trajguide(
        &[
            "model",
            "convert",
            "--input",
            src.to_str().unwrap(),
            "--output",
            "m.tgm",
        ],
        &d,
    ));
    ok(&trajguide(
        &[
            "model", "eval", "--model", "m.tgm", "--data", data, "--json", "e.json",
        ],
        &d,
    ));
    ok(&trajguide(
        &[
            "model", "infer", "--model", "m.tgm", "--input", data, "--output", "p.csv",
        ],
        &d,
    ));
    let truth = rows(&std::fs::read_to_string(data).unwrap());
    let pred: Vec<[f64; 2]> = std::fs::read_to_string(d.join("p.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let (a, b) = l.split_once(',').unwrap();
            [a.parse().unwrap(), b.parse().unwrap()]
        })
        .collect();
    assert_eq!(pred.len(), truth.len());
    let mut mae = [0f64; 2];
    for (p, (_, t)) in pred.iter().zip(&truth) {
        let n = t[0].hypot(t[1]);
        for k in 0..2 {
            mae[k] += (p[k] - t[k] / n).abs() / truth.len() as f64;
        }
    }
    let e = json(&d.join("e.json"));
    assert_eq!(e["metrics"]["rows"], truth.len());
    assert_eq!(e["precision"], "f32");
    for (k, name) in ["linear", "angular"].iter().enumerate() {
        let got = e["metrics"]["mae"][name].as_f64().unwrap();
        assert!(
            (got - mae[k]).abs() < 1e-5,
            "{name}: json {got}, infer {}",
            mae[k]
        );
    }
    // A shipped model by name, where a file is also taken.
    let out = ok(&trajguide(
        &[
            "model", "infer", "--model", "mlp", "--input", data, "--output", "q.csv",
        ],
        &d,
    ));
    assert!(out.contains(&format!("{} rows", truth.len())), "{out}");
    assert!(ok(&trajguide(&["model", "inspect", "--model", "cnn"], &d)).contains("int8"));
    let said = ok(&trajguide(
        &["model", "eval", "--model", "mlp", "--data", data],
        &d,
    ));
    assert!(
        said.contains(&format!("mlp (mlp, int8) on {data} ({} rows", truth.len())),
        "{said}"
    );
}

/// `train --skip-empty` leaves out exactly the rows without a line cell, and says so.
#[test]
fn train_skip_empty_leaves_out_the_empty_grids() {
    let d = scratch("wf-skip");
    let mut text = std::fs::read_to_string(fixtures().join("nn/data_small.csv")).unwrap();
    let full = rows(&text).len();
    let empty = 37;
    for k in 0..empty {
        text.push_str(&"0,".repeat(1024));
        text.push_str(&format!("1,{}\n", (k as f32 - 18.0) / 20.0));
    }
    std::fs::write(d.join("data.csv"), &text).unwrap();
    let train = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "train", "--data", "data.csv", "--epochs", "1", "--output", out,
        ];
        args.extend(extra);
        ok(&trajguide(&args, &d))
    };
    let said = train("skip.safetensors", &["--skip-empty"]);
    assert!(
        said.contains(&format!("{empty} rows with an empty grid left out")),
        "{said}"
    );
    let m = json(&d.join("skip.metrics.json"));
    let r = &m["rows"];
    assert_eq!(r["skipped_empty"], empty);
    let sum = |r: &serde_json::Value| {
        ["train", "test", "validation"]
            .iter()
            .map(|k| r[k].as_u64().unwrap() as usize)
            .sum::<usize>()
    };
    assert_eq!(sum(r), full);
    train("all.safetensors", &[]);
    let m = json(&d.join("all.metrics.json"));
    assert_eq!(m["rows"]["skipped_empty"], 0);
    assert_eq!(sum(&m["rows"]), full + empty);
}

/// A single frame's grid is printed only with `--show` (the built-in sample always shows it).
#[test]
fn single_frame_preprocess_is_quiet_unless_shown() {
    let d = scratch("wf-show");
    let frame = fixtures().join("frames/rr_160.png");
    let frame = frame.to_str().unwrap();
    let tree = fixtures().join("trees");
    let tree = std::fs::read_dir(&tree)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .unwrap();
    let tree = tree.to_str().unwrap();
    let grid_rows = |s: &str| {
        s.lines()
            .filter(|l| l.len() == 32 && l.chars().all(|c| c == '#' || c == '.'))
            .count()
    };
    let quiet = ok(&trajguide(
        &["preprocess", "--input", frame, "--tree", tree],
        &d,
    ));
    assert_eq!(grid_rows(&quiet), 0, "{quiet}");
    assert!(quiet.contains("cells set"), "{quiet}");
    let shown = ok(&trajguide(
        &["preprocess", "--input", frame, "--tree", tree, "--show"],
        &d,
    ));
    assert_eq!(grid_rows(&shown), 32, "{shown}");
}

/// `drive --log` records each frame's number and the network's raw outputs: the same as
/// `stream` gives for the same frames.
#[test]
fn drive_log_has_the_networks_raw_outputs_as_stream_gives_them() {
    let d = scratch("wf-drive-log");
    let (left, _) = common::curve_frames(&d, 5);
    let log = d.join("run.jsonl");
    let tree = common::tree();
    ok(&trajguide(
        &[
            "drive",
            "--camera",
            left.to_str().unwrap(),
            "--motor",
            "none",
            "--model",
            "mlp",
            "--tree",
            &tree,
            "--fps",
            "5",
            "--dry-run",
            "--log",
            log.to_str().unwrap(),
        ],
        &d,
    ));
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut files: Vec<_> = std::fs::read_dir(&left)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut input = Vec::new();
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        input.extend(format!("png {}\n", bytes.len()).as_bytes());
        input.extend(bytes);
    }
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .args(["stream", "--model", "mlp", "--tree", &tree, "--fps", "5"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::io::Write::write_all(&mut child.stdin.take().unwrap(), &input).unwrap();
    let streamed = child.wait_with_output().unwrap();
    assert!(streamed.status.success());
    let streamed: Vec<serde_json::Value> = String::from_utf8_lossy(&streamed.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(streamed.len(), files.len());
    let framed: Vec<&serde_json::Value> = rows.iter().filter(|r| !r["frame"].is_null()).collect();
    assert_eq!(framed.len(), files.len(), "every frame numbered once");
    let mut compared = 0;
    for (k, r) in framed.iter().enumerate() {
        assert_eq!(r["frame"], k + 1);
        let s = &streamed[k];
        assert_eq!(r["raw"].is_null(), s["raw"].is_null(), "{r}\n{s}");
        if let (Some(a), Some(b)) = (r["raw"].as_array(), s["raw"].as_array()) {
            for i in 0..2 {
                let (a, b) = (a[i].as_f64().unwrap(), b[i].as_f64().unwrap());
                assert!((a - b).abs() < 1e-6, "{r}\n{s}");
            }
            compared += 1;
        }
    }
    assert!(compared >= 3, "only {compared} frames steered");
}

/// The preprocessing is typed once: `preprocess` records it beside its CSV, `train` carries the
/// record into the model, and `model convert` uses it with no options; an explicit option
/// still wins, with a note.
#[test]
fn preprocessing_settings_travel_from_the_dataset_to_the_model() {
    let d = scratch("wf-sidecar");
    let frame = fixtures().join("frames/rr_170.png");
    let tree = fixtures().join("trees/rr_line.json");
    let out = ok(&trajguide(
        &[
            "preprocess",
            "--input",
            frame.to_str().unwrap(),
            "--tree",
            tree.to_str().unwrap(),
            "--blur",
            "3",
            "--binarize",
            "90",
            "--output",
            "g.csv",
        ],
        &d,
    ));
    assert!(out.contains("g.preprocess.json"), "{out}");
    let record = json(&d.join("g.preprocess.json"));
    assert_eq!(
        record,
        serde_json::json!({"tree": "rr_line", "blur": 3, "binarize": 90, "grid": "32x32", "roi": null})
    );
    // A labelled dataset made that way carries the same record.
    std::fs::copy(fixtures().join("nn/data_small.csv"), d.join("data.csv")).unwrap();
    std::fs::copy(d.join("g.preprocess.json"), d.join("data.preprocess.json")).unwrap();
    let train = |data: &str, output: &str| {
        ok(&trajguide(
            &[
                "train", "--data", data, "--epochs", "1", "--output", output, "--split", "60/20/20",
            ],
            &d,
        ))
    };
    let out = train("data.csv", "m.safetensors");
    assert!(
        out.contains("preprocessing recorded in the model") && out.contains("blur 3, binarize 90"),
        "{out}"
    );
    let convert = |input: &str, extra: &[&str], output: &str| {
        let mut args = vec!["model", "convert", "--input", input, "--output", output];
        args.extend_from_slice(extra);
        let o = trajguide(&args, &d);
        assert!(o.status.success(), "{}", stderr(&o));
        let inspected = ok(&trajguide(&["model", "inspect", "--model", output], &d));
        (stderr(&o), inspected)
    };
    let (note, inspected) = convert("m.safetensors", &[], "m.tgm");
    assert!(
        note.contains("preprocessing as recorded in m.safetensors"),
        "{note}"
    );
    assert!(
        inspected.contains("grid 32x32, blur 3, binarize 90, region whole frame")
            && inspected.contains("\"rr_line\""),
        "{inspected}"
    );
    let (note, inspected) = convert("m.safetensors", &["--blur", "5"], "m5.tgm");
    assert!(note.contains("--blur 5 (was 3) override"), "{note}");
    assert!(inspected.contains("blur 5, binarize 90"), "{inspected}");
    // The same values written differently are no override; another tree is.
    let (note, _) = convert(
        "m.safetensors",
        &["--grid", "32X32", "--roi", "full"],
        "same.tgm",
    );
    assert!(!note.contains("override"), "{note}");
    let magenta = fixtures().join("trees/magenta.json");
    let (note, inspected) = convert(
        "m.safetensors",
        &["--tree", magenta.to_str().unwrap()],
        "t.tgm",
    );
    assert!(
        note.contains("--tree") && note.contains("(was rr_line)"),
        "{note}"
    );
    assert!(inspected.contains("\"magenta\""), "{inspected}");
    // Without a record, train says what to do.
    std::fs::copy(fixtures().join("nn/data_small.csv"), d.join("bare.csv")).unwrap();
    let out = train("bare.csv", "b.safetensors");
    assert!(
        out.contains("no bare.preprocess.json beside the data"),
        "{out}"
    );
    let (note, inspected) = convert("b.safetensors", &[], "b.tgm");
    assert!(!note.contains("recorded"), "{note}");
    assert!(
        inspected.contains("grid 32x32, blur 5, binarize 127, region whole frame"),
        "{inspected}"
    );
    // A record that cannot describe the data is refused by train.
    std::fs::write(
        d.join("bare.preprocess.json"),
        r#"{"tree": "t", "blur": 5, "binarize": 127, "grid": "24x16", "roi": null}"#,
    )
    .unwrap();
    let o = trajguide(
        &[
            "train",
            "--data",
            "bare.csv",
            "--epochs",
            "1",
            "--output",
            "c.safetensors",
        ],
        &d,
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("bare.preprocess.json: grid 24x16 is not the data's 1024 pixels"),
        "{}",
        stderr(&o)
    );
}
