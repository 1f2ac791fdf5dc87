//! Bad input across every subcommand, as a hostile new user would give it: missing, empty,
//! junk, truncated and directory inputs; outputs onto an input, into a missing directory, onto
//! a directory or a device; counts and reals out of range.
//!
//! Every case must end, with no panic (exit 101) or abort (134), with exactly one line on
//! stderr, `error: ...`, naming the problem (the bad path's file name or the option); it
//! must leave no new file behind and change no file in its directory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

mod common;

use common::scratch;

/// A case: the arguments and what the error line must name.
#[derive(Clone, Debug)]
struct Case {
    args: Vec<String>,
    needle: String,
}

/// The kinds of argument slot a template has.
#[derive(Clone, PartialEq)]
enum Slot {
    /// An input file, copied from the fixture of this name.
    File(&'static str),
    /// An input directory of this fixture.
    Dir(&'static str),
    /// An output file with this extension.
    Out(String),
    /// An output directory.
    OutDir,
}

fn slot(token: &str) -> Option<Slot> {
    Some(match token {
        "@model" => Slot::File("m.tgm"),
        "@tree" => Slot::File("t.json"),
        "@frame" => Slot::File("f.png"),
        "@csv" => Slot::File("d.csv"),
        "@st" => Slot::File("s.safetensors"),
        "@robot" => Slot::File("r.json"),
        "@script" => Slot::File("keys.txt"),
        "@images" => Slot::Dir("images"),
        "@masks" => Slot::Dir("masks"),
        "@frames" => Slot::Dir("frames"),
        "@outdir" => Slot::OutDir,
        t if t.starts_with("@out.") => Slot::Out(t[5..].to_owned()),
        _ => return None,
    })
}

/// Command lines that are valid as written (the bad cases vary one argument each), with the
/// numeric options to break and the kind of value each takes.
const TEMPLATES: &[(&str, &[(&str, Kind)])] = &[
    (
        "convert --input @st --output @out.tgm",
        &[("--binarize", Kind::Byte)],
    ),
    (
        "convert --input @st --precision i8 --calibration @csv --output @out.tgm",
        &[("--grid", Kind::Grid)],
    ),
    ("inspect @model", &[]),
    ("inspect --model @model", &[]),
    ("infer --model @model --input @csv --output @out.csv", &[]),
    (
        "eval --model @model --data @csv --plot @out.png --json @out.json",
        &[("--plot-rows", Kind::Count)],
    ),
    (
        "preprocess --input @frame --tree @tree --output @out.csv",
        &[
            ("--blur", Kind::Count),
            ("--binarize", Kind::Byte),
            ("--grid", Kind::Grid),
            ("--roi", Kind::Roi),
        ],
    ),
    (
        "preprocess --input @frame --tree @tree --stages @outdir",
        &[("--switch-after", Kind::Count)],
    ),
    (
        "train --data @csv --epochs 1 --output @out.safetensors",
        &[
            ("--epochs", Kind::Count),
            ("--batch", Kind::Count),
            ("--lr", Kind::Real),
            ("--patience", Kind::Count),
            ("--max-rows", Kind::Count),
            ("--split", Kind::Split),
        ],
    ),
    (
        "sim --controller @model --tree @tree --seconds 1 --report @out.json",
        &[
            ("--fps", Kind::Real),
            ("--speed", Kind::Real),
            ("--laps", Kind::Count),
            ("--seconds", Kind::Real),
            ("--clutter", Kind::Amount),
            ("--occlusion", Kind::Amount),
            ("--vignette", Kind::Real),
            ("--gaps", Kind::Real),
            ("--camera-height", Kind::Real),
            ("--camera-tilt", Kind::Real),
            ("--latency", Kind::Real),
            ("--motion-blur", Kind::Real),
            ("--exposure-drift", Kind::Real),
            ("--grid", Kind::Grid),
        ],
    ),
    ("sim --config @robot --seconds 1 --plot @out.png", &[]),
    (
        "sim --seconds 1 --report @out.json --animation @out.gif --trace @out.csv --frames @outdir",
        &[],
    ),
    (
        "suite --tracks 1 --kinds s-curve --controllers @model --tree @tree --config @robot --report @out.json",
        &[
            ("--tracks", Kind::Count),
            ("--clutter", Kind::Amount),
            ("--gaps", Kind::Real),
        ],
    ),
    (
        "drive --camera @frames --motor none --model @model --tree @tree --config @robot --frames 2 --dry-run --log @out.jsonl",
        &[
            ("--frames", Kind::Count),
            ("--fps", Kind::Real),
            ("--width", Kind::Count),
            ("--height", Kind::Count),
        ],
    ),
    (
        "record --camera @frames --motor none --teleop script:@script --tree @tree --config @robot --frames 2 --output @out.csv",
        &[("--frames", Kind::Count), ("--bad-seconds", Kind::Real)],
    ),
    (
        "capture --camera @frames --output @outdir --count 2 --every 0",
        &[("--count", Kind::Count), ("--every", Kind::Real)],
    ),
    (
        "threshold train --images @images --masks @masks --output @out.json",
        &[
            ("--max-depth", Kind::Count),
            ("--holdout-fraction", Kind::Real),
            ("--negatives-per-line", Kind::Count),
        ],
    ),
    (
        "threshold score --tree @tree --images @images --masks @masks",
        &[],
    ),
    (
        "dataset synth --tracks 1 --frames 10 --tree @tree --output @out.csv",
        &[
            ("--tracks", Kind::Count),
            ("--frames", Kind::Count),
            ("--vignette", Kind::Real),
        ],
    ),
    (
        "dataset survey --count 2 --output @outdir",
        &[("--count", Kind::Count)],
    ),
    (
        "dataset dagger --model @model --data @csv --rounds 1 --tracks 1 --output @outdir",
        &[
            ("--rounds", Kind::Count),
            ("--tracks", Kind::Count),
            ("--rows", Kind::Count),
            ("--epochs", Kind::Count),
            ("--lr", Kind::Real),
        ],
    ),
    (
        "transfer --colors blue --survey 2 --holdout 2 --tracks 1 --config @robot --output @outdir",
        &[
            ("--survey", Kind::Count),
            ("--holdout", Kind::Count),
            ("--tracks", Kind::Count),
        ],
    ),
    ("demo --track oval --output @outdir", &[]),
];

#[derive(Clone, Copy)]
enum Kind {
    /// A positive count.
    Count,
    /// A count that may be 0.
    Amount,
    /// A finite real (each option has its own range).
    Real,
    /// 0..=255.
    Byte,
    /// WxH.
    Grid,
    /// x,y,w,h.
    Roi,
    /// train/test/validation percentages.
    Split,
}

fn bad_values(kind: Kind) -> &'static [&'static str] {
    match kind {
        Kind::Count => &[
            "0",
            "-1",
            "x",
            "18446744073709551615",
            "18446744073709551616",
            "4294967296",
        ],
        Kind::Amount => &["-1", "x", "18446744073709551615", "4294967296"],
        Kind::Real => &["nan", "inf", "-inf", "-1e30", "1e30", "x"],
        Kind::Byte => &["256", "-1", "x"],
        Kind::Grid => &[
            "0x0",
            "65x65",
            "4294967296x1",
            "10000x10000",
            "32",
            "32x",
            "axb",
        ],
        Kind::Roi => &[
            "0,0,0,0",
            "0,0,100000,1",
            "18446744073709551615,0,1,1",
            "1,2,3",
            "x",
        ],
        Kind::Split => &["100/0/0", "50/50", "-10/60/50", "80/10/20", "x"],
    }
}

/// The fixtures every case's directory starts with.
fn populate(dir: &Path) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let copy = |from: &str, to: &str| {
        std::fs::copy(root.join(from), dir.join(to)).unwrap_or_else(|e| panic!("{from}: {e}"));
    };
    copy("assets/models/mlp_i8.tgm", "m.tgm");
    copy("assets/trees/yellow.json", "t.json");
    copy("assets/sample/frame.png", "f.png");
    copy("tests/fixtures/nn/mlp.safetensors", "s.safetensors");
    // A small dataset: the first rows of the Keras fixture's data.
    let data = std::fs::read_to_string(root.join("tests/fixtures/nn/data_small.csv")).unwrap();
    let head: Vec<&str> = data.lines().take(41).collect();
    std::fs::write(dir.join("d.csv"), head.join("\n") + "\n").unwrap();
    std::fs::write(dir.join("r.json"), "{\"v_max\": 0.4}\n").unwrap();
    std::fs::write(dir.join("keys.txt"), "0.1 up\n0.3 quit\n").unwrap();
    for d in ["images", "masks", "frames"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    let survey = root.join("tests/fixtures/real_masks/r2d2");
    let mut n = 0;
    for e in std::fs::read_dir(&survey).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.contains("mask") || n >= 2 || !name.ends_with(".png") {
            continue;
        }
        let mask = survey.join(name.replace(".png", "_mask.png"));
        if mask.is_file() {
            std::fs::copy(&p, dir.join("images").join(&name)).unwrap();
            std::fs::copy(&mask, dir.join("masks").join(&name)).unwrap();
            n += 1;
        }
    }
    assert!(
        n == 2,
        "two survey images with masks in {}",
        survey.display()
    );
    // A named pipe stands for every file that is not a regular one (a device such as
    // /dev/null, a socket): an output there must be refused, never replaced. (A real device
    // is not used: a regression would replace it on the test machine.)
    let made = Command::new("mkfifo").arg(dir.join("fifo")).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo");
    // A symbolic link to nothing: writing through it must not replace the link.
    std::os::unix::fs::symlink("nothing-here", dir.join("dangling")).unwrap();
    copy("assets/sample/frame.png", "frames/frame_0000.png");
    copy("assets/sample/frame.png", "frames/frame_0001.png");
}

/// The bad stand-ins for an input file of fixture `name`: (file name, why).
fn bad_files(dir: &Path, name: &str) -> Vec<String> {
    let ext = name.rsplit('.').next().unwrap();
    let good = std::fs::read(dir.join(name)).unwrap();
    let mut out = Vec::new();
    let mut put = |file: String, bytes: &[u8]| {
        std::fs::write(dir.join(&file), bytes).unwrap();
        out.push(file);
    };
    put(format!("empty.{ext}"), b"");
    put(
        format!("junk.{ext}"),
        &(0..997u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect::<Vec<_>>(),
    );
    put(format!("cut.{ext}"), &good[..good.len() / 2]);
    if matches!(ext, "json" | "csv" | "txt") {
        put(format!("wrong.{ext}"), b"[1, \"two\", {\"x\": null}]\n");
    }
    if name == "r.json" {
        // robot.json is strict at every level: unknown fields and wrong types are named.
        for (file, text) in [
            ("vmax.json", r#"{"vmax": 0.8}"#),
            ("motr.json", r#"{"motr": {"left_channel": 2}}"#),
            ("string.json", r#"{"v_max": "1"}"#),
            ("linefield.json", r#"{"line": {"max_fil": 0.5}}"#),
            ("negative.json", r#"{"w_max": -1}"#),
            ("motorfield.json", r#"{"motor": {"watchdog": 300}}"#),
        ] {
            put(file.to_owned(), text.as_bytes());
        }
    }
    std::fs::create_dir_all(dir.join(format!("adir.{ext}"))).unwrap();
    out.push(format!("adir.{ext}"));
    out.push(format!("nowhere/none.{ext}"));
    out
}

/// All cases of one template.
fn cases_of(template: &str, numeric: &[(&str, Kind)], dir: &Path) -> Vec<Case> {
    let tokens: Vec<&str> = template.split(' ').collect();
    let mut cases = Vec::new();
    let fill = |i: usize, with: &str| -> Vec<String> {
        tokens
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let t = if k == i { with } else { t };
                expand(t)
            })
            .collect()
    };
    let inputs: Vec<(usize, Slot)> = tokens
        .iter()
        .enumerate()
        .filter_map(|(i, t)| {
            let t = t.strip_prefix("script:").unwrap_or(t);
            slot(t).map(|s| (i, s))
        })
        .collect();
    for (i, s) in inputs.clone() {
        let script = tokens[i].starts_with("script:");
        let pre = if script { "script:" } else { "" };
        match s {
            Slot::File(name) => {
                for bad in bad_files(dir, name) {
                    let needle = Path::new(&bad)
                        .file_name()
                        .unwrap()
                        .to_string_lossy()
                        .into_owned();
                    cases.push(Case {
                        args: fill(i, &format!("{pre}{bad}")),
                        needle,
                    });
                }
            }
            Slot::Dir(name) => {
                let empty = format!("empty_{name}");
                std::fs::create_dir_all(dir.join(&empty)).unwrap();
                for bad in [empty, "f.png".to_owned(), format!("nowhere_{name}")] {
                    cases.push(Case {
                        args: fill(i, &bad),
                        needle: bad.clone(),
                    });
                }
            }
            Slot::Out(ext) => {
                // Onto each input file, into a missing directory, onto a directory, a device.
                let mut targets: Vec<String> = inputs
                    .iter()
                    .filter_map(|(_, s)| match s {
                        Slot::File(n) => Some((*n).to_owned()),
                        _ => None,
                    })
                    .collect();
                targets.push(format!("nowhere/out.{ext}"));
                targets.push("images".to_owned());
                targets.push("fifo".to_owned());
                // Into a directory the command reads (a camera's frames, a survey), and
                // through a symbolic link to nothing.
                for (_, s) in &inputs {
                    if let Slot::Dir(name) = s {
                        targets.push(format!("{name}/out.{ext}"));
                    }
                }
                targets.push("dangling".to_owned());
                for t in targets {
                    cases.push(Case {
                        args: fill(i, &t),
                        needle: t.clone(),
                    });
                }
            }
            Slot::OutDir => {
                for t in ["f.png", "nowhere/deeper/out", "fifo"] {
                    cases.push(Case {
                        args: fill(i, t),
                        needle: t.to_owned(),
                    });
                }
            }
        }
    }
    // Two outputs of one command given the same name: the second would replace the first.
    let outputs: Vec<usize> = inputs
        .iter()
        .filter(|(_, s)| matches!(s, Slot::Out(_) | Slot::OutDir))
        .map(|&(i, _)| i)
        .collect();
    if let [a, b, ..] = outputs[..] {
        let same = "twice.out";
        let mut args = fill(a, same);
        args[b] = same.to_owned();
        cases.push(Case {
            args,
            needle: same.to_owned(),
        });
    }
    let base: Vec<String> = tokens.iter().map(|t| expand(t)).collect();
    for &(option, kind) in numeric {
        for value in bad_values(kind) {
            let mut args = base.clone();
            match args.iter().position(|a| a == option) {
                Some(k) => args[k + 1] = (*value).to_owned(),
                None => {
                    args.push(option.to_owned());
                    args.push((*value).to_owned());
                }
            }
            cases.push(Case {
                args,
                needle: option.to_owned(),
            });
        }
    }
    cases
}

/// A template token as an argument: fixtures by name, outputs under fresh names.
fn expand(token: &str) -> String {
    let (pre, t) = match token.strip_prefix("script:") {
        Some(rest) => ("script:", rest),
        None => ("", token),
    };
    let s = match slot(t) {
        Some(Slot::File(name)) => name.to_owned(),
        Some(Slot::Dir(name)) => name.to_owned(),
        Some(Slot::Out(ext)) => format!("out.{ext}"),
        Some(Slot::OutDir) => "outdir".to_owned(),
        None => t.to_owned(),
    };
    format!("{pre}{s}")
}

/// Every file under `dir` with its contents.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let kind = std::fs::symlink_metadata(&p).unwrap().file_type();
            if kind.is_dir() {
                out.insert(p.strip_prefix(dir).unwrap().join(""), Vec::new());
                stack.push(p);
            } else if !kind.is_file() {
                // Never read (a fifo would block): it must stay what it is.
                out.insert(
                    p.strip_prefix(dir).unwrap().to_owned(),
                    b"<not a file>".to_vec(),
                );
            } else {
                let bytes = std::fs::read(&p).unwrap_or_default();
                out.insert(p.strip_prefix(dir).unwrap().to_owned(), bytes);
            }
        }
    }
    out
}

/// What went wrong with a case, if anything.
fn check(case: &Case, dir: &Path) -> Option<String> {
    let before = snapshot(dir);
    let mut child = Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .args(&case.args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run trajguide");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            return Some("hangs (killed after 30 s)".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut err = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let after = snapshot(dir);
    let mut problems = Vec::new();
    match status.code() {
        Some(1 | 2) => {}
        Some(0) => problems.push("succeeded".to_owned()),
        Some(c) => problems.push(format!("exit {c}")),
        None => problems.push(format!("killed: {status}")),
    }
    let lines: Vec<&str> = err.lines().collect();
    if lines.len() != 1 || !lines[0].starts_with("error: ") {
        problems.push(format!("stderr is not one error line: {err:?}"));
    } else if !lines[0].contains(&case.needle) {
        problems.push(format!(
            "error does not name {:?}: {}",
            case.needle, lines[0]
        ));
    }
    for (p, bytes) in &before {
        match after.get(p) {
            None => problems.push(format!("removed {}", p.display())),
            Some(b) if b != bytes => problems.push(format!("changed {}", p.display())),
            _ => {}
        }
    }
    for p in after.keys() {
        if !before.contains_key(p) {
            problems.push(format!("left {}", p.display()));
        }
    }
    (!problems.is_empty()).then(|| problems.join("; "))
}

#[test]
fn every_subcommand_refuses_bad_input_with_one_error_line_and_loses_nothing() {
    let root = scratch("bad-input");
    let proto = root.join("proto");
    std::fs::create_dir_all(&proto).unwrap();
    populate(&proto);
    let mut all = Vec::new();
    for (template, numeric) in TEMPLATES {
        all.extend(cases_of(template, numeric, &proto));
    }
    let filter = std::env::var("BAD_INPUT_FILTER").unwrap_or_default();
    all.retain(|c| c.args.join(" ").contains(&filter));
    let total = all.len();
    eprintln!("{total} cases");
    let queue = Mutex::new(all.into_iter().enumerate().collect::<Vec<_>>());
    let failures = Mutex::new(Vec::new());
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get().min(4));
    std::thread::scope(|s| {
        for w in 0..workers {
            let (queue, failures, root, proto) = (&queue, &failures, &root, &proto);
            s.spawn(move || {
                let dir = root.join(format!("w{w}"));
                loop {
                    let Some((i, case)) = queue.lock().unwrap().pop() else {
                        break;
                    };
                    // A fresh copy of the fixtures for each case.
                    let _ = std::fs::remove_dir_all(&dir);
                    copy_dir(proto, &dir);
                    if let Some(why) = check(&case, &dir) {
                        failures
                            .lock()
                            .unwrap()
                            .push(format!("#{i} {}: {why}", case.args.join(" ")));
                    }
                }
            });
        }
    });
    let mut failures = failures.into_inner().unwrap();
    failures.sort();
    for f in &failures {
        eprintln!("{f}");
    }
    assert!(
        total >= 300 || !filter.is_empty(),
        "only {total} cases: the table shrank"
    );
    assert!(
        failures.is_empty(),
        "{} of {total} cases failed",
        failures.len()
    );
    let _ = std::fs::remove_dir_all(&root);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let target = to.join(p.file_name().unwrap());
        let kind = std::fs::symlink_metadata(&p).unwrap().file_type();
        if kind.is_dir() {
            copy_dir(&p, &target);
        } else if kind.is_symlink() {
            std::os::unix::fs::symlink(std::fs::read_link(&p).unwrap(), &target).unwrap();
        } else if !kind.is_file() {
            let made = Command::new("mkfifo").arg(&target).status();
            assert!(made.is_ok_and(|s| s.success()), "mkfifo");
        } else {
            std::fs::copy(&p, &target).unwrap();
        }
    }
}

/// The templates themselves are valid (the quick ones are run): a bad case fails because of
/// its one bad argument.
#[test]
fn the_templates_run_as_written() {
    for (template, _) in TEMPLATES {
        let dir = scratch("bad-input-templates");
        populate(&dir);
        let slow = [
            "suite",
            "dataset dagger",
            "transfer",
            "demo",
            "train",
            "threshold train",
        ];
        if slow.iter().any(|s| template.starts_with(s)) {
            continue;
        }
        let args: Vec<String> = template.split(' ').map(expand).collect();
        let o = Command::new(env!("CARGO_BIN_EXE_trajguide"))
            .args(&args)
            .current_dir(&dir)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{template}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

/// Errors that once named the wrong cause: a tree file that cannot be read was said to hold
/// several trees, and a grid of another size than the network's inputs converted silently
/// into a model that never drove.
#[test]
fn errors_name_the_real_cause() {
    let dir = scratch("real-cause");
    populate(&dir);
    std::fs::write(dir.join("junk.json"), b"not json").unwrap();
    let score: &[&str] = &[
        "threshold",
        "score",
        "--tree",
        "junk.json",
        "--images",
        "images",
        "--masks",
        "masks",
    ];
    let convert: &[&str] = &[
        "model",
        "convert",
        "--input",
        "s.safetensors",
        "--grid",
        "16x16",
        "--output",
        "x.tgm",
    ];
    common::assert_one_error_line(
        &[
            (score, "junk.json: tree JSON"),
            (
                convert,
                "grid 16x16 has 256 cells, but s.safetensors takes 1024 inputs",
            ),
        ],
        &dir,
    );
    assert!(!dir.join("x.tgm").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
