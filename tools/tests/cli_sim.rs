//! The simulating and learning commands end to end: `sim`, `dataset`, `threshold`, `suite`,
//! `transfer` and `dagger`, through the binary.

mod common;

use common::{assert_one_error_line, fixtures, scratch, stderr, trajguide};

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
    // Two seconds are too few for a lap: the report says the time ran out, and how far it got.
    let o = trajguide(
        &[
            "sim",
            "--track",
            "s-curve",
            "--report",
            "short.json",
            "--seconds",
            "2",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("short.json")).unwrap()).unwrap();
    assert_eq!(r["completed"], false, "{r}");
    let stops = r["stops"].to_string();
    assert!(
        stops.contains("out of time with") && stops.contains("m driven"),
        "{r}"
    );
    let o = trajguide(&["sim", "--track", "spiral"], &d);
    assert!(!o.status.success() && stderr(&o).contains("track `spiral`"));
}

#[test]
fn sim_traces_every_step_as_the_report_counts_them() {
    // Most of the tape gone: the baseline loses the line, holds and finds it again.
    let d = scratch("sim_trace");
    let o = trajguide(
        &[
            "sim",
            "--track",
            "oval",
            "--gaps",
            "0.6",
            "--seconds",
            "12",
            "--report",
            "r.json",
            "--trace",
            "t.csv",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    let text = std::fs::read_to_string(d.join("t.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // 50 steps a second (the simulator's rate) for 12 s, each row as wide as the header
    // (no quoted field holds a comma here).
    assert_eq!(rows.len(), 600);
    assert!(rows.iter().all(|row| row.len() == header.len()));
    let frames = rows
        .iter()
        .filter(|row| row[col("new_frame")] == "1")
        .count();
    assert_eq!(frames as u64, r["frames"].as_u64().unwrap(), "{r}");
    let cte = |row: &Vec<&str>| row[col("cte_m")].parse::<f64>().unwrap();
    let max = rows.iter().map(cte).fold(0.0, f64::max);
    assert!(
        (max - r["max_cte_m"].as_f64().unwrap()).abs() < 1e-4,
        "{max} {r}"
    );
    // Every loss the report counts is a step from following to "line lost" in the trace.
    let state = |row: &Vec<&str>| row[col("state")].trim_matches('"').to_owned();
    let losses = rows
        .windows(2)
        .filter(|w| state(&w[0]) == "following" && state(&w[1]) == "line lost")
        .count();
    let events = r["line_lost_events"].as_u64().unwrap();
    assert!(events > 0, "{r}");
    assert_eq!(losses as u64, events, "{r}");
    // A frame's sight is quoted text; a step without a frame has none.
    assert!(
        rows.iter()
            .all(|row| (row[col("new_frame")] == "1") == row[col("sight")].starts_with('"'))
    );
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
