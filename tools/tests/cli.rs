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
