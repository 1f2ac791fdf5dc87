//! `trajguide stream`: frames on stdin, one JSON line per frame on stdout, checked against
//! `preprocess` and `model infer` on the same frames; bad input is one error line.

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use common::{fixtures, scratch, stderr};

/// `trajguide stream ARGS` started with `input` written to its stdin by a thread.
fn spawn_stream(
    args: &[&str],
    input: Vec<u8>,
) -> (std::process::Child, std::thread::JoinHandle<()>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .arg("stream")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&input);
    });
    (child, writer)
}

fn stream(args: &[&str], input: &[u8]) -> std::process::Output {
    let (child, writer) = spawn_stream(args, input.to_vec());
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    out
}

fn sample_tree() -> String {
    fixtures()
        .join("../../assets/trees/sample.json")
        .display()
        .to_string()
}

/// The racingrobot frames as `png LEN` records, and their paths.
fn png_frames(n: usize) -> (Vec<u8>, Vec<std::path::PathBuf>) {
    let mut input = Vec::new();
    let mut paths = Vec::new();
    for k in 0..n {
        let p = fixtures().join(format!("frames/rr_{}.png", 160 + k));
        let bytes = std::fs::read(&p).unwrap();
        input.extend(format!("png {}\n", bytes.len()).as_bytes());
        input.extend(&bytes);
        paths.push(p);
    }
    (input, paths)
}

#[test]
fn each_frame_gives_the_line_preprocess_and_infer_give() {
    let d = scratch("stream");
    let tree = sample_tree();
    let (input, paths) = png_frames(8);
    let o = stream(&["--model", "mlp", "--tree", &tree], &input);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), paths.len());
    assert!(stderr(&o).contains("stream: 8 frames"), "{}", stderr(&o));
    // The same frames through `preprocess` (a CSV of grids) and `model infer`.
    let dir = d.join("frames");
    std::fs::create_dir_all(&dir).unwrap();
    for p in &paths {
        std::fs::copy(p, dir.join(p.file_name().unwrap())).unwrap();
    }
    let run = |args: &[&str]| {
        let o = common::trajguide(args, &d);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    };
    run(&[
        "preprocess",
        "--input",
        "frames",
        "--tree",
        &tree,
        "--output",
        "g.csv",
    ]);
    run(&[
        "model", "infer", "--model", "mlp", "--input", "g.csv", "--output", "p.csv",
    ]);
    // The grids the network read, as the stream reports them, through `model infer`.
    let mut csv = (0..1024)
        .map(|i| format!("p{i}"))
        .collect::<Vec<_>>()
        .join(",");
    csv.push('\n');
    let steered: Vec<&serde_json::Value> = lines.iter().filter(|l| !l["raw"].is_null()).collect();
    assert!(steered.len() >= 4, "{} frames steered", steered.len());
    for l in &steered {
        let g = l["grid"].as_str().unwrap();
        assert_eq!(g.len(), 1024);
        let cells: Vec<String> = g.chars().map(String::from).collect();
        csv.push_str(&cells.join(","));
        csv.push('\n');
    }
    std::fs::write(d.join("steered.csv"), csv).unwrap();
    run(&[
        "model",
        "infer",
        "--model",
        "mlp",
        "--input",
        "steered.csv",
        "--output",
        "q.csv",
    ]);
    let preds = std::fs::read_to_string(d.join("q.csv")).unwrap();
    for (l, pred) in steered.iter().zip(preds.lines().skip(1)) {
        let want: Vec<f64> = pred
            .split(',')
            .take(2)
            .map(|v| v.parse().unwrap())
            .collect();
        let raw = &l["raw"];
        for k in 0..2 {
            let got = raw[k].as_f64().unwrap();
            assert!((got - want[k]).abs() < 1e-6, "{l}: infer {want:?}");
        }
        let dir = l["direction"].as_array().unwrap();
        let n = want[0].hypot(want[1]);
        for k in 0..2 {
            assert!((dir[k].as_f64().unwrap() - want[k] / n).abs() < 1e-4, "{l}");
        }
    }
    // The line rule only clears cells: every reported grid is inside `preprocess`'s grid.
    let grids = std::fs::read_to_string(d.join("g.csv")).unwrap();
    for (l, row) in lines.iter().zip(grids.lines().skip(1)) {
        let Some(g) = l["grid"].as_str() else {
            continue;
        };
        for (c, p) in g.chars().zip(row.split(',')) {
            assert!(c == '0' || p == "1", "{l}");
        }
    }
}

#[test]
fn raw_frames_and_bad_input() {
    let tree = sample_tree();
    // A raw RGB frame: uniform grey has no line.
    let mut input = b"rgb 64 48\n".to_vec();
    input.extend(std::iter::repeat_n(128u8, 64 * 48 * 3));
    let o = stream(&["--model", "baseline", "--tree", &tree], &input);
    assert!(o.status.success(), "{}", stderr(&o));
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    // No line: the guide does not steer, and the line rule says why.
    assert!(line["grid"].is_null() && line["raw"].is_null(), "{line}");
    assert!(line["direction"].is_null(), "{line}");
    assert!(
        line["sight"].as_str().is_some_and(|s| !s.is_empty()),
        "{line}"
    );
    let cases: &[(&[u8], &str)] = &[
        (b"tiff 3 3\n", "frame 0: header `tiff 3 3` is not"),
        (b"rgb 64 0\n", "frame 0: height `0` is not 1..=4096"),
        (
            b"rgb 64 48\nabc",
            "frame 0: 3 of 9216 bytes before the end of the input",
        ),
        (b"png 5\nhello", "frame 0"),
        (&[b'x'; 100], "frame 0: header"),
    ];
    for (input, needle) in cases {
        let o = stream(&["--model", "baseline", "--tree", &tree], input);
        let err = stderr(&o);
        assert!(!o.status.success(), "{needle}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.starts_with("error: ") && err.contains(needle), "{err}");
    }
}

/// A reader that stops reading (`| head -1`) ends the stream quietly with 141.
#[test]
fn a_closed_stdout_ends_the_stream_quietly() {
    let tree = sample_tree();
    let (mut input, _) = png_frames(1);
    let one = input.clone();
    for _ in 0..300 {
        input.extend(&one);
    }
    let (mut child, writer) = spawn_stream(&["--model", "mlp", "--tree", &tree], input);
    let mut out = child.stdout.take().unwrap();
    let mut first = [0u8; 16];
    std::io::Read::read_exact(&mut out, &mut first).unwrap();
    assert!(
        first.starts_with(b"{"),
        "{:?}",
        String::from_utf8_lossy(&first)
    );
    drop(out);
    let status = child.wait().unwrap();
    writer.join().unwrap();
    assert_eq!(status.code(), Some(141));
}
