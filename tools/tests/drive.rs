//! `trajguide drive` on replayed simulator frames: the Roboteq bytes it would send turn the
//! right way, the run ends with a stop and its reason, and bad inputs give one error line.

mod common;

use common::{curve_frames, scratch, stderr, trajguide, tree};

/// The `(channel 1, channel 2)` speeds of every `!S` pair printed.
fn speed_pairs(stdout: &str) -> Vec<(i32, i32)> {
    let mut pairs = Vec::new();
    for line in stdout.lines().filter(|l| l.contains(" tx ")) {
        let mut ch = [None, None];
        for cmd in line.split("\\r") {
            let cmd = cmd.rsplit(" tx ").next().unwrap_or(cmd);
            let parts: Vec<&str> = cmd.split_whitespace().collect();
            if let ["!S", c, rpm] = parts[..] {
                let i = if c == "1" { 0 } else { 1 };
                ch[i] = rpm.parse::<i32>().ok();
            }
        }
        if let [Some(a), Some(b)] = ch {
            pairs.push((a, b));
        }
    }
    pairs
}

#[test]
fn replayed_curves_turn_the_right_way_and_the_run_ends_stopped() {
    let d = scratch("curves");
    let (left, right) = curve_frames(&d, 5);
    // No acceleration limit to speak of, so each frame's command shows at once; 5 fps leaves a
    // busy machine time to process every frame (the summary counts them).
    let config = d.join("robot.json");
    std::fs::write(&config, br#"{"max_accel_rpm_s": 100000}"#).unwrap();
    let log = d.join("run.jsonl");
    for (dir, turns_left) in [(&left, true), (&right, false)] {
        let _ = std::fs::remove_file(&log);
        let o = trajguide(
            &[
                "drive",
                "--camera",
                dir.to_str().unwrap(),
                "--motor",
                "none",
                "--model",
                "mlp",
                "--tree",
                &tree(),
                "--config",
                config.to_str().unwrap(),
                "--fps",
                "5",
                "--dry-run",
                "--log",
                log.to_str().unwrap(),
            ],
            &d,
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.contains("tx ^ECHOF 1\\r^RWD 500\\r"), "{out}");
        // Channel 1 is the left wheel by default.
        let moving: Vec<_> = speed_pairs(&out)
            .into_iter()
            .filter(|&(l, r)| l != 0 || r != 0)
            .collect();
        assert!(moving.len() >= 3, "{out}");
        for &(l, r) in &moving {
            assert!(l > 0 && r > 0, "driving forward: {l} {r}\n{out}");
            if turns_left {
                assert!(r > l, "left curve: right wheel faster ({l} {r})\n{out}");
            } else {
                assert!(l > r, "right curve: left wheel faster ({l} {r})\n{out}");
            }
        }
        // It ends with both motors stopped and the reason.
        let tx: Vec<&str> = out.lines().filter(|l| l.contains(" tx ")).collect();
        assert!(tx.last().unwrap().ends_with("!MS 1\\r!MS 2\\r"), "{out}");
        let stopped = out
            .lines()
            .find(|l| l.contains(" stopped: camera: end of frames"));
        assert!(stopped.is_some_and(|l| l.contains("5 from")), "{out}");
        // Said once: the final reason is not repeated after the same state line.
        assert_eq!(
            out.matches("stopped: camera: end of frames").count(),
            1,
            "{out}"
        );
        assert!(out.contains("drove 5 frames"), "{out}");
        // One JSON object per cycle, the last one stopped.
        let text = std::fs::read_to_string(&log).unwrap();
        let rows: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert!(rows.len() >= 5, "{text}");
        assert!(rows.iter().filter(|r| r["new_frame"] == true).count() == 5);
        let last = rows.last().unwrap();
        assert!(
            last["state"].as_str().unwrap().starts_with("stopped"),
            "{last}"
        );
        let w_sign = rows
            .iter()
            .map(|r| r["w"].as_f64().unwrap())
            .fold(0.0, |a, w| a + w);
        assert_eq!(w_sign > 0.0, turns_left, "{text}");
    }
    // Looping replay, cut short by --frames: still ends with both motors stopped.
    let o = trajguide(
        &[
            "drive",
            "--camera",
            left.to_str().unwrap(),
            "--motor",
            "none",
            "--model",
            "mlp",
            "--tree",
            &tree(),
            "--fps",
            "30",
            "--loop",
            "--frames",
            "7",
            "--dry-run",
        ],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains(" stopped: --frames 7 reached"), "{out}");
    assert!(out.contains("drove 7 frames"), "{out}");
    let last_tx = out.lines().rfind(|l| l.contains(" tx ")).unwrap();
    // The stop is the last thing written (status queries may share its line).
    assert!(last_tx.ends_with("!MS 1\\r!MS 2\\r"), "{out}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bad_inputs_give_one_error_line() {
    let d = scratch("bad");
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    image::RgbImage::new(8, 8)
        .save(frames.join("f.png"))
        .unwrap();
    let frames = frames.to_str().unwrap().to_owned();
    let t = tree();
    let cases: [(&[&str], &str); 5] = [
        (
            &["--camera", "/dev/video97", "--motor", "none"],
            "/dev/video97: no such device",
        ),
        (
            &["--camera", "/dev/null", "--motor", "none"],
            "not a V4L2 device",
        ),
        (
            &["--camera", "/dev/video0", "--motor", "none", "--fps", "7"],
            "6, 15 or 30",
        ),
        (
            &["--camera", "missing_dir", "--motor", "none"],
            "missing_dir",
        ),
        (
            &["--camera", &frames, "--motor", "/dev/ttyACM9"],
            "/dev/ttyACM9",
        ),
    ];
    for (args, want) in cases {
        let mut all = vec!["drive", "--model", "mlp", "--tree", &t];
        all.extend_from_slice(args);
        let o = trajguide(&all, &d);
        assert!(!o.status.success(), "{args:?}");
        let err = stderr(&o);
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(want),
            "{args:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn capture_writes_frames_as_opencv_converts_them_and_never_overwrites() {
    let d = scratch("capture");
    let cam = d.join("cam");
    std::fs::create_dir_all(&cam).unwrap();
    std::fs::copy(
        common::fixtures().join("frames/yuyv_rr172_640x480.yuyv"),
        cam.join("f0.yuyv"),
    )
    .unwrap();
    let out = d.join("survey");
    let args = [
        "capture",
        "--camera",
        cam.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
        "--count",
        "1",
        "--every",
        "0",
    ];
    for n in 0..2 {
        let o = trajguide(&args, &d);
        assert!(o.status.success(), "{}", stderr(&o));
        // The PNG holds OpenCV's COLOR_YUV2RGB_YUYV of the frame (its CRC from golden.py).
        let png = image::open(out.join(format!("frame_{n:04}.png")))
            .unwrap()
            .to_rgb8();
        assert_eq!(png.dimensions(), (640, 480));
        assert_eq!(crc32fast::hash(png.as_raw()), 3_083_689_297);
    }
    // The second run added frame_0001 beside frame_0000.
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 2);
    // A camera that ends early says how far it got.
    let mut more = args.to_vec();
    more[6] = "3";
    let o = trajguide(&more, &d);
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("after 1 of 3 frames") && err.contains("end of frames"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// `drive ... | head -1`: the reader of the live lines goes away. That is a fault like any
/// other: the run stops its motors and says why on stderr, instead of the quiet exit of a
/// command that only prints.
#[test]
fn a_closed_stdout_stops_the_run_and_says_so() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let d = scratch("drive-pipe");
    let (left, _) = curve_frames(&d, 3);
    let mut child = Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .args([
            "drive",
            "--camera",
            left.to_str().unwrap(),
            "--motor",
            "none",
        ])
        .args([
            "--model",
            "mlp",
            "--tree",
            &tree(),
            "--dry-run",
            "--loop",
            "--fps",
            "100",
        ])
        .current_dir(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.contains(" tx "), "{first}");
    // The reader is dropped here: the next line the run prints fails.
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > std::time::Duration::from_secs(30) {
            let _ = child.kill();
            panic!("drive kept running with its stdout closed");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert_eq!(
        err.lines().last(),
        Some("error: stopped on a fault: stdout was closed"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
