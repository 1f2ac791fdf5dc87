//! The `trajguide` binary as a user meets it: outputs, and one clear error line for bad input.

use std::path::Path;

mod common;

use common::{assert_one_error_line, fixtures, scratch, stderr, trajguide};

#[test]
fn demo_runs_on_built_in_defaults() {
    let d = scratch("demo");
    let o = trajguide(&["preprocess"], &d);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let grid_rows = text
        .lines()
        .filter(|l| l.len() == 32 && l.chars().all(|c| c == '#' || c == '.'));
    assert_eq!(grid_rows.count(), 32, "{text}");
    for stage in ["1_frame", "2_blur", "3_hsv", "4_mask", "5_grid", "overview"] {
        assert!(
            d.join(format!("trajguide-demo/sample_{stage}.png"))
                .is_file(),
            "{stage}"
        );
    }
}

#[test]
fn csv_of_a_directory_matches_the_opencv_golden_grids() {
    // The r2d2 frames at blur 5 / T 127 / 32x32 with the r2d2 tree, against golden.json.
    let golden: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("golden.json")).unwrap())
            .unwrap();
    let d = scratch("dir");
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let mut want = Vec::new();
    for case in golden["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let plain = case["blur"] == 5
            && case["threshold"] == 127
            && case["roi"].is_null()
            && case["grid"] == serde_json::json!([32, 32])
            && case["tree"] == "trees/r2d2_dark.json";
        if plain && name.starts_with("r2d2_") {
            let file = Path::new(case["frame"].as_str().unwrap())
                .file_name()
                .unwrap();
            std::fs::copy(
                fixtures().join(case["frame"].as_str().unwrap()),
                frames.join(file),
            )
            .unwrap();
            want.push((
                file.to_owned(),
                case["grid_bits"].as_str().unwrap().to_owned(),
            ));
        }
    }
    assert!(want.len() >= 10);
    want.sort();
    preprocess_r2d2_frames(&d);
    let csv = std::fs::read_to_string(d.join("grids.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("p0,p1,") && header.ends_with(",p1023,frame"));
    // Each row names its frame: match by name, not by order.
    let rows: std::collections::HashMap<String, String> = lines
        .map(|l| {
            let (bits, frame) = l.rsplit_once(',').unwrap();
            (frame.to_owned(), bits.replace(',', ""))
        })
        .collect();
    assert_eq!(rows.len(), want.len());
    for (file, bits) in &want {
        assert_eq!(rows.get(file.to_str().unwrap()), Some(bits), "{file:?}");
    }
}

/// `preprocess` of `dir/frames` with the R2D2 tree into `dir/grids.csv`.
fn preprocess_r2d2_frames(dir: &Path) {
    let tree = fixtures().join("trees/r2d2_dark.json");
    let o = trajguide(
        &[
            "preprocess",
            "--tree",
            tree.to_str().unwrap(),
            "--input",
            "frames",
            "--output",
            "grids.csv",
        ],
        dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn bad_input_gives_one_error_line_and_a_non_zero_exit() {
    let d = scratch("errors");
    std::fs::write(
        d.join("bad.json"),
        br#"{"name": "x", "nodes": [{"channel": "h", "le": 3}]}"#,
    )
    .unwrap();
    std::fs::write(d.join("short.yuyv"), [0u8; 10]).unwrap();
    let tree = fixtures().join("trees/rr_line.json");
    let tree = tree.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["preprocess", "--tree", "missing.json"], "missing.json"),
        (
            &["preprocess", "--tree", "bad.json"],
            "split node lacks `left`",
        ),
        (
            &[
                "preprocess",
                "--tree",
                tree,
                "--input",
                "short.yuyv",
                "--width",
                "4",
                "--height",
                "4",
            ],
            "raw frame is 10 bytes, the given size needs 32",
        ),
        (
            &["preprocess", "--tree", tree, "--input", "short.yuyv"],
            "needs --width and --height",
        ),
        (&["preprocess", "--blur", "4"], "'4' for '--blur <BLUR>'"),
        (&["preprocess", "--grid", "32"], "not WxH"),
        (
            &["preprocess", "--roi", "0,0,10,10"],
            "smaller than the grid",
        ),
        (
            &["preprocess", "--roi", "300,0,100,100"],
            "--roi 300,0,100,100 does not fit the 320x240 frame",
        ),
        (&["preprocess", "--color", "purple"], "no colour `purple`"),
        (
            &["preprocess", "--output", "x.txt"],
            "must end in .csv or .png",
        ),
    ];
    assert_one_error_line(cases, &d);
}

#[test]
fn convert_inspect_infer_round_trip() {
    let d = scratch("nn");
    let nn = fixtures().join("nn");
    let src = nn.join("mlp.safetensors");
    let data = nn.join("data_small.csv");
    let tree = fixtures().join("trees/rr_line.json");
    for (precision, out) in [("f32", "mlp.tgm"), ("i8", "mlp_i8.tgm")] {
        let mut args = vec![
            "convert",
            "--input",
            src.to_str().unwrap(),
            "--output",
            out,
            "--precision",
            precision,
            "--tree",
            tree.to_str().unwrap(),
        ];
        if precision == "i8" {
            args.extend(["--calibration", data.to_str().unwrap()]);
        }
        let o = trajguide(&args, &d);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains("409102"),
            "Keras parameter count missing: {text}"
        );
        let o = trajguide(&["inspect", out], &d);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains(if precision == "i8" { "int8" } else { "f32" })
                && text
                    .contains("colour tree (for information; any tree may be used): \"rr_line\"")
                && text.contains("region whole frame"),
            "{text}"
        );
        let pred = format!("{precision}.csv");
        let o = trajguide(
            &[
                "infer",
                "--model",
                out,
                "--input",
                data.to_str().unwrap(),
                "--output",
                &pred,
            ],
            &d,
        );
        assert!(o.status.success(), "{}", stderr(&o));
    }
    // The CSV targets are the Keras MLP's outputs normalised to unit length: the predictions'
    // direction must agree with them, and int8 must stay close to f32.
    let read = |f: &str| -> Vec<(f32, f32)> {
        std::fs::read_to_string(d.join(f))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let (a, b) = l.split_once(',').unwrap();
                (a.parse().unwrap(), b.parse().unwrap())
            })
            .collect()
    };
    let (f, q) = (read("f32.csv"), read("i8.csv"));
    let targets: Vec<(f32, f32)> = std::fs::read_to_string(&data)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f32> = l
                .split(',')
                .skip(1024)
                .take(2)
                .map(|x| x.parse().unwrap())
                .collect();
            (v[0], v[1])
        })
        .collect();
    assert_eq!(f.len(), 200);
    for ((a, b), t) in f.iter().zip(&q).zip(&targets) {
        let n = (a.0 * a.0 + a.1 * a.1).sqrt();
        assert!(
            (a.0 / n - t.0).abs() < 1e-4 && (a.1 / n - t.1).abs() < 1e-4,
            "{a:?} vs target {t:?}"
        );
        assert!(
            (a.0 - b.0).abs() < 0.05 && (a.1 - b.1).abs() < 0.05,
            "int8 {b:?} vs f32 {a:?}"
        );
    }
}

#[test]
fn bad_model_files_give_one_error_line() {
    let d = scratch("nnerr");
    std::fs::write(d.join("junk.tgm"), b"TGMODEL\0garbage").unwrap();
    std::fs::write(d.join("junk.safetensors"), b"not safetensors").unwrap();
    std::fs::write(d.join("bad.csv"), "p0,p1\n0,1\n").unwrap();
    let src = fixtures().join("nn/mlp.safetensors");
    let src = src.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["inspect", "junk.tgm"], "truncated"),
        (&["inspect", "missing.tgm"], "missing.tgm"),
        (
            &[
                "convert",
                "--input",
                "junk.safetensors",
                "--output",
                "x.tgm",
            ],
            "safetensors",
        ),
        (
            &[
                "convert",
                "--input",
                src,
                "--output",
                "x.tgm",
                "--precision",
                "i8",
            ],
            "--calibration",
        ),
        (
            &[
                "convert",
                "--input",
                src,
                "--output",
                "x.tgm",
                "--precision",
                "f16",
            ],
            "invalid value 'f16' for '--precision <PRECISION>' [possible values: f32, i8]",
        ),
        (
            &[
                "convert",
                "--input",
                src,
                "--output",
                "x.tgm",
                "--precision",
                "i8",
                "--calibration",
                "bad.csv",
            ],
            "header must start",
        ),
    ];
    for (args, needle) in cases {
        let o = trajguide(args, &d);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    assert!(
        !d.join("x.tgm").exists(),
        "a failed conversion left an output file"
    );
}

#[test]
fn sim_writes_a_report_and_a_plot() {
    let d = scratch("sim");
    let o = trajguide(
        &[
            "sim",
            "--track",
            "s-curve",
            "--report",
            "r.json",
            "--plot",
            "run.png",
            "--seconds",
            "60",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    for key in [
        "completed",
        "laps",
        "progress_m",
        "mean_cte_m",
        "max_cte_m",
        "mean_speed_mps",
        "line_lost_events",
        "stops",
        "frames",
    ] {
        assert!(!r[key].is_null(), "{key} missing in {r}");
    }
    assert_eq!(r["completed"], true, "{r}");
    assert!(d.join("run.png").is_file());
    let o = trajguide(&["sim", "--track", "spiral"], &d);
    assert!(!o.status.success() && stderr(&o).contains("track `spiral`"));
}

#[test]
fn dataset_synth_writes_unit_targets_and_mirrors() {
    let d = scratch("synth");
    let o = trajguide(
        &[
            "dataset", "synth", "--tracks", "2", "--frames", "24", "--mirror", "--output", "d.csv",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(d.join("d.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("p0,p1,") && header.ends_with("p1023,linear,angular,run"));
    let rows: Vec<Vec<f32>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() >= 48, "{} rows", rows.len());
    for pair in rows.chunks_exact(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!(
            ((a[1024].powi(2) + a[1025].powi(2)).sqrt() - 1.0).abs() < 1e-4,
            "target not unit length"
        );
        assert_eq!(a[1025], -b[1025], "mirrored row negates angular");
        for y in 0..32 {
            for x in 0..32 {
                assert_eq!(a[y * 32 + x], b[y * 32 + 31 - x], "mirrored grid");
            }
        }
    }
    let ones: f32 = rows
        .iter()
        .map(|r| r[..1024].iter().sum::<f32>())
        .sum::<f32>()
        / rows.len() as f32;
    assert!(ones > 10.0 && ones < 300.0, "mean set bits {ones}");
    // Domain randomisation changes the worlds, not the row format: unit targets still, and
    // other grids than the unvaried run's.
    let o = trajguide(
        &[
            "dataset", "synth", "--tracks", "2", "--frames", "24", "--vary", "--output", "v.csv",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let varied = std::fs::read_to_string(d.join("v.csv")).unwrap();
    let vrows: Vec<Vec<f32>> = varied
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(vrows.len() >= 12, "{} rows", vrows.len());
    for r in &vrows {
        assert!(((r[1024].powi(2) + r[1025].powi(2)).sqrt() - 1.0).abs() < 1e-4);
    }
    assert_ne!(vrows[0][..1024], rows[0][..1024]);
}

#[test]
fn threshold_train_learns_the_survey_tape() {
    let d = scratch("thr");
    let o = trajguide(
        &[
            "dataset", "survey", "--color", "green", "--count", "5", "--output", "s",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let o = trajguide(
        &[
            "threshold",
            "train",
            "--images",
            "s",
            "--masks",
            "s",
            "--name",
            "green",
            "--output",
            "t.json",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("held-out"), "{text}");
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("t.json")).unwrap()).unwrap();
    let held = written["training"]["held_out"]["accuracy"]
        .as_f64()
        .expect("held-out accuracy in the JSON");
    assert!(held > 0.95, "held-out accuracy {held}: {text}");
    let set =
        trajguide_core::TreeSet::from_json(&std::fs::read(d.join("t.json")).unwrap()).unwrap();
    assert_eq!(set.trees()[0].name(), "green");
    let o = trajguide(
        &[
            "threshold",
            "train",
            "--images",
            "s",
            "--masks",
            "missing",
            "--output",
            "u.json",
        ],
        &d,
    );
    assert!(
        !o.status.success() && stderr(&o).contains("no mask"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn learning_commands_give_one_error_line_for_bad_input() {
    let d = scratch("learn-errors");
    std::fs::write(d.join("bad.csv"), "p0,p1,linear,angular\n0,1,1,0\n").unwrap();
    let small = fixtures().join("nn/data_small.csv");
    let small = small.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["dataset", "survey", "--light", "dim", "--output", "s"],
            "invalid value 'dim' for '--light <LIGHT>' [possible values: mixed, full, low]",
        ),
        (
            &[
                "train",
                "--arch",
                "rnn",
                "--data",
                small,
                "--output",
                "m.safetensors",
            ],
            "invalid value 'rnn' for '--arch <ARCH>' [possible values: mlp, cnn]",
        ),
        (
            &[
                "train",
                "--data",
                "missing.csv",
                "--output",
                "m.safetensors",
            ],
            "missing.csv",
        ),
        (
            &["train", "--data", "bad.csv", "--output", "m.safetensors"],
            "header must be p0,...,p1023[,frame],linear,angular",
        ),
        (
            &["train", "--data", small, "--output", "m.bin"],
            "must end in .safetensors",
        ),
        (
            &[
                "train",
                "--data",
                small,
                "--split",
                "70/20",
                "--output",
                "m.safetensors",
            ],
            "not three numbers",
        ),
        (
            &["eval", "--model", "m.onnx", "--data", small],
            "expected a .tgm or .safetensors model",
        ),
        (
            &["suite", "--conditions", "fog", "--tracks", "1"],
            "condition `fog` is not one of",
        ),
        (
            &["demo", "--controller", "missing.tgm"],
            "controller `missing.tgm` is not",
        ),
    ];
    assert_one_error_line(cases, &d);
    assert!(!d.join("m.safetensors").exists());
}

#[test]
fn demo_drives_the_shipped_mlp_and_writes_its_picture() {
    let d = scratch("sim-demo");
    let o = trajguide(&["demo", "--output", "out"], &d);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("mlp on random:9001: completed"), "{text}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("out/report.json")).unwrap()).unwrap();
    assert_eq!(report["completed"], true);
    assert!(report["mean_cte_m"].as_f64().unwrap() < 0.03, "{report}");
    assert!(image::open(d.join("out/run.png")).is_ok());
}

/// The paper's colour-transfer run is allowed: a model trained with the yellow tree drives
/// blue tape with the blue tree, with one note and no refusal. A pipeline whose preprocessing
/// differs from the model's is refused with both values and the option that fixes it.
#[test]
fn another_tree_is_a_note_and_a_preprocessing_mismatch_names_the_fix() {
    let d = scratch("model-check");
    let o = trajguide(
        &[
            "sim",
            "--controller",
            "mlp",
            "--color",
            "blue",
            "--seconds",
            "2",
            "--report",
            "r.json",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("note: the model was trained with colour tree `yellow`; following `sim_blue`"),
        "{err}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("r.json")).unwrap()).unwrap();
    assert!(report["progress_m"].as_f64().unwrap() > 0.3, "{report}");
    std::fs::write(d.join("bad_line.json"), br#"{"line": {"max_fill": 0}}"#).unwrap();
    std::fs::write(
        d.join("one_of_two.json"),
        br#"{"colors": [{"name": "a", "nodes": [{"line": true}]}, {"name": "b", "nodes": [{"line": false}]}]}"#,
    )
    .unwrap();
    let mlp = ["sim", "--controller", "mlp", "--seconds", "1"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> { [&mlp[..], extra].concat() };
    let (blur, binarize, grid, roi) = (
        with(&["--blur", "3"]),
        with(&["--binarize", "100"]),
        with(&["--grid", "16x16"]),
        with(&["--roi", "0,100,640,380"]),
    );
    assert_one_error_line(
        &[
            (
                &blur,
                "trained with blur 5 but the pipeline uses blur 3; run with --blur 5",
            ),
            (
                &binarize,
                "trained with threshold 127 but the pipeline uses threshold 100; run with --binarize 127",
            ),
            (
                &grid,
                "grid 32x32 but the pipeline uses grid 16x16; run with --grid 32x32",
            ),
            (
                &roi,
                "region of interest whole frame but the pipeline uses region of interest 0,100,640,380; drop --roi",
            ),
            (&with(&["--roi", "0,0,0,5"]), "region `0,0,0,5` is empty"),
            (&with(&["--grid", "65x65"]), "between 1x1 and 64x64"),
            (
                &["sim", "--controller", "baseline", "--roi", "0,0,10000,10"],
                "--roi 0,0,10000,10 does not fit the 640x480 frame",
            ),
            (&with(&["--config", "missing.json"]), "missing.json"),
            (
                &with(&["--config", "bad_line.json"]),
                "`line.max_fill` is out of range",
            ),
            (
                &["suite", "--tracks", "1", "--colors", "purple"],
                "invalid value 'purple' for '--colors <COLORS>' [possible values: yellow, blue, red, green, black]",
            ),
            (
                &[
                    "suite",
                    "--tracks",
                    "1",
                    "--colors",
                    "blue",
                    "--tree",
                    "one_of_two.json",
                ],
                "no tree named `blue`",
            ),
            (
                &[
                    "threshold",
                    "train",
                    "--images",
                    ".",
                    "--masks",
                    ".",
                    "--output",
                    "t.json",
                    "--negatives-per-line",
                    "0",
                ],
                "--negatives-per-line `0` is not 1 to 100 or auto",
            ),
        ],
        &d,
    );
    assert!(!d.join("t.json").exists());
}

/// `preprocess` names each row's frame; `infer` carries the name to its predictions.
#[test]
fn the_frame_column_goes_from_preprocess_through_infer() {
    let d = scratch("frame-column");
    std::fs::create_dir_all(d.join("frames")).unwrap();
    for name in ["r2d2_img.png", "r2d2_img1.png"] {
        std::fs::copy(
            fixtures().join("frames").join(name),
            d.join("frames").join(name),
        )
        .unwrap();
    }
    let tree = fixtures().join("trees/r2d2_dark.json");
    preprocess_r2d2_frames(&d);
    let o = trajguide(
        &[
            "infer",
            "--model",
            &format!("{}/../assets/models/mlp_i8.tgm", env!("CARGO_MANIFEST_DIR")),
            "--input",
            "grids.csv",
            "--output",
            "pred.csv",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let pred = std::fs::read_to_string(d.join("pred.csv")).unwrap();
    let lines: Vec<&str> = pred.lines().collect();
    assert_eq!(lines[0], "linear,angular,frame");
    let frames: Vec<&str> = lines[1..]
        .iter()
        .map(|l| l.rsplit(',').next().unwrap())
        .collect();
    assert_eq!(frames, ["r2d2_img.png", "r2d2_img1.png"]);
    // A frame name the unquoted CSV cannot hold is refused before anything is written.
    std::fs::copy(
        fixtures().join("frames/r2d2_img.png"),
        d.join("frames/a,b.png"),
    )
    .unwrap();
    assert_one_error_line(
        &[(
            &[
                "preprocess",
                "--tree",
                tree.to_str().unwrap(),
                "--input",
                "frames",
                "--output",
                "new.csv",
            ],
            "`a,b.png` contains a comma",
        )],
        &d,
    );
    assert!(!d.join("new.csv").exists());
}

/// The colour-transfer test in small: survey, learn and drive blue tape with the yellow MLP.
#[test]
fn transfer_learns_a_tree_and_drives_another_colour() {
    let d = scratch("transfer");
    let o = trajguide(
        &[
            "transfer",
            "--colors",
            "blue",
            "--survey",
            "8",
            "--holdout",
            "4",
            "--tracks",
            "1",
            "--controllers",
            "mlp",
            "--conditions",
            "full",
            "--output",
            "t",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("mlp          blue    random   0.5@6   full              1/1 (100 %)"),
        "{text}"
    );
    let trees = std::fs::read_to_string(d.join("t/trees.json")).unwrap();
    let set = trajguide_core::TreeSet::from_json(trees.as_bytes()).unwrap();
    assert_eq!(set.trees()[0].name(), "blue");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("t/report.json")).unwrap()).unwrap();
    assert_eq!(report[0]["color"], "blue");
    assert!(report[0]["mean_cte_m"].as_f64().unwrap() < 0.03, "{report}");
    assert_one_error_line(
        &[
            (
                &["transfer", "--colors", "purple", "--output", "u"],
                "purple",
            ),
            (&["transfer", "--survey", "1", "--output", "u"], "--survey"),
        ],
        &d,
    );
}

/// The hard worlds from the command line: a `hard:` track in a condition at a speed, with its
/// difficulty and conditions in the report, and one error line for each bad world option.
#[test]
fn suite_drives_hard_tracks_and_reports_their_difficulty() {
    let d = scratch("hard-suite");
    std::fs::write(d.join("robot.json"), br#"{"search_s": 3}"#).unwrap();
    let o = trajguide(
        &[
            "suite",
            "--kinds",
            "hard",
            "--speeds",
            "0.5@15",
            "--conditions",
            "latency",
            "--controllers",
            "baseline",
            "--tracks",
            "1",
            "--first-seed",
            "1",
            "--config",
            "robot.json",
            "--report",
            "r.json",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("baseline     yellow  hard     0.5@15  latency"),
        "{text}"
    );
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("r.json")).unwrap()).unwrap();
    let run = &r[0];
    assert_eq!(run["track"]["name"], "hard:1", "{run}");
    let radius = run["track"]["min_radius_m"].as_f64().unwrap();
    assert!((0.29..0.35).contains(&radius), "{run}");
    assert!(run["track"]["sharpest_turn_deg_in_1m"].as_f64().unwrap() >= 150.0);
    assert_eq!(run["conditions"]["latency_ms"], 100.0);
    assert_eq!(run["conditions"]["fps"], 15.0);
    assert_eq!(run["completed"], true, "{run}");
    assert_one_error_line(
        &[
            (
                &["suite", "--speeds", "fast", "--tracks", "1"],
                "speed `fast` is not V@FPS",
            ),
            (
                &["suite", "--kinds", "spiral", "--tracks", "1"],
                "track kind `spiral` is not one of random, hard, figure8, s-curve",
            ),
            (
                &["suite", "--camera-height", "5", "--tracks", "1"],
                "'--camera-height <CAMERA_HEIGHT>': 5 is not in 0.1..=2",
            ),
            (
                &["sim", "--camera-tilt", "90", "--seconds", "1"],
                "'--camera-tilt <CAMERA_TILT>': 90 is not in 5..=85",
            ),
            (
                &["sim", "--latency", "-5", "--seconds", "1"],
                "'--latency <LATENCY>': -5 is not in 0..=1000",
            ),
            (
                &["sim", "--motion-blur", "1000", "--seconds", "1"],
                "'--motion-blur <MOTION_BLUR>': 1000 is not in 0..=100",
            ),
            (
                &["suite", "--exposure-drift", "0.9", "--tracks", "1"],
                "'--exposure-drift <EXPOSURE_DRIFT>': 0.9 is not in 0..=0.6",
            ),
            (
                &["sim", "--track", "hard:x", "--seconds", "1"],
                "track seed `x` is not a number",
            ),
        ],
        &d,
    );
}

/// `dataset dagger` refuses what cannot work before it drives anything.
#[test]
fn dagger_refuses_bad_input_with_one_error_line() {
    let d = scratch("dagger-errors");
    let small = fixtures().join("nn/data_small.csv");
    std::fs::copy(&small, d.join("demo.csv")).unwrap();
    std::fs::write(d.join("bad.csv"), "p0,p1,linear,angular\n0,1,1,0\n").unwrap();
    assert_one_error_line(
        &[
            (
                &[
                    "dataset",
                    "dagger",
                    "--data",
                    "missing.csv",
                    "--output",
                    "o",
                ],
                "cannot read missing.csv",
            ),
            (
                &["dataset", "dagger", "--data", "bad.csv", "--output", "o"],
                "bad.csv",
            ),
            (
                &[
                    "dataset", "dagger", "--data", "demo.csv", "--rounds", "0", "--output", "o",
                ],
                "'--rounds <ROUNDS>': 0 is not in 1..=50",
            ),
            (
                &["dataset", "dagger", "--data", "demo.csv", "--output", "."],
                "holds --data",
            ),
            (
                &[
                    "dataset", "dagger", "--data", "demo.csv", "--model", "baseline", "--output",
                    "o",
                ],
                "is not a network",
            ),
            (
                &[
                    "dataset", "dagger", "--data", "demo.csv", "--arch", "rnn", "--output", "o",
                ],
                "invalid value 'rnn' for '--arch <ARCH>' [possible values: mlp, cnn]",
            ),
        ],
        &d,
    );
}

/// A very tall frame gives stage pictures of bounded size: the overview is capped in height
/// (it used to scale the square grid picture to the frame's height, quadratic in memory).
#[test]
fn stage_pictures_of_a_tall_frame_stay_small() {
    let d = scratch("tall");
    let frame = image::RgbImage::from_fn(32, 8000, |x, y| {
        image::Rgb([(x * 7 + y * 3) as u8, 200, (y % 256) as u8])
    });
    frame.save(d.join("tall.png")).unwrap();
    let o = trajguide(&["preprocess", "--input", "tall.png", "--stages", "st"], &d);
    assert!(o.status.success(), "{}", stderr(&o));
    let overview = image::open(d.join("st/tall_overview.png")).unwrap();
    assert!(
        overview.height() <= 960 + 16,
        "overview {}x{}",
        overview.width(),
        overview.height()
    );
}

/// `convert` refuses a source model nothing could use, and writes nothing: a NaN weight, a
/// negative BatchNorm variance.
#[test]
fn convert_refuses_models_with_unusable_weights() {
    let d = scratch("convert-bad");
    let source = std::fs::read(fixtures().join("nn/mlp.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&source).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&source).unwrap();
    let with = |name: &str, value: f32, file: &str| {
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.shape().to_vec(), t.data().to_vec()))
            .collect();
        let t = tensors.iter_mut().find(|t| t.0 == name).unwrap();
        t.2[..4].copy_from_slice(&value.to_le_bytes());
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
            .iter()
            .map(|(n, s, b)| {
                let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b);
                (n.clone(), v.unwrap())
            })
            .collect();
        let bytes = safetensors::serialize(views, meta.metadata().clone()).unwrap();
        std::fs::write(d.join(file), bytes).unwrap();
    };
    with("dense_1.kernel", f32::NAN, "nan.safetensors");
    with("bn_0.moving_variance", -1.0, "negvar.safetensors");
    let nan = [
        "convert",
        "--input",
        "nan.safetensors",
        "--output",
        "out.tgm",
    ];
    let negvar = [
        "convert",
        "--input",
        "negvar.safetensors",
        "--output",
        "out.tgm",
    ];
    assert_one_error_line(
        &[
            (&nan[..], "is not finite"),
            (&negvar[..], "is not positive"),
        ],
        &d,
    );
    assert!(!d.join("out.tgm").exists());
}
