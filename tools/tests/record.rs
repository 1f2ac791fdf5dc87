//! `trajguide record` with a scripted teleop, a replayed camera and the Roboteq emulator on a
//! pty: the dataset it writes (grids, unit-length commands, times, soft-deleted rows) is what
//! training reads, the wheels follow the keys, and a killed recording keeps all but the last
//! second.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{assert_one_error_line, curve_frames, scratch, trajguide};
use rustix::process::{Pid, Signal, kill_process};
use trajguide_hal_mock::emulator::{self, Emulator};
use trajguide_tools::data;

/// `(linear, angular, t, bad)` of every row, checking each row's shape on the way.
fn rows(csv: &str) -> Vec<(f32, f32, f32, bool)> {
    let mut lines = csv.lines();
    let header = lines.next().expect("header");
    assert!(header.starts_with("p0,p1,"), "{}", &header[..20]);
    assert!(header.ends_with(",p1023,linear,angular,t,bad"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 1028, "{l}");
            assert!(f[..1024].iter().all(|&p| p == "0" || p == "1"));
            let n = |i: usize| f[i].parse::<f32>().unwrap();
            (n(1024), n(1025), n(1026), f[1027] == "1")
        })
        .collect()
}

fn script(dir: &Path, text: &str) -> String {
    let p = dir.join("keys.txt");
    std::fs::write(&p, text).unwrap();
    format!("script:{}", p.display())
}

/// `record` looping `frames` at 10 fps with `motor` and the teleop `keys` into `out`.
fn record_args(frames: &Path, motor: &Path, keys: &str, out: &Path) -> Vec<String> {
    let mut args = vec!["record", "--camera"];
    args.push(frames.to_str().unwrap());
    args.extend(["--loop", "--fps", "10", "--motor", motor.to_str().unwrap()]);
    args.extend(["--teleop", keys, "--output", out.to_str().unwrap()]);
    args.into_iter().map(String::from).collect()
}

/// `record_args` started in `dir` in the background.
fn spawn_record(args: &[String], dir: &Path, stderr: Stdio) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("start trajguide record")
}

#[test]
fn recording_writes_what_training_reads_and_the_wheels_follow_the_keys() {
    let d = scratch("record");
    let (frames, _) = curve_frames(&d, 6);
    let (emu, port) = emulator::on_pty(Emulator::new()).unwrap();
    let keys = script(&d, "0 up\n0 up\n0 up\n0.8 left\n1.5 bad\n2.0 quit\n");
    let out = d.join("run.csv");
    let mut args = record_args(&frames, &port, &keys, &out);
    args.extend(["--bad-seconds".into(), "0.5".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = trajguide(&args, &d);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("stopped: quit key"), "{stdout}");
    assert!(!d.join("run.csv.part").exists());
    let text = std::fs::read_to_string(&out).unwrap();
    let rows = rows(&text);
    // 2 s at 10 fps; a loaded machine may drop a few frames.
    assert!(
        (12..=21).contains(&rows.len()),
        "{} rows\n{stdout}",
        rows.len()
    );
    let straight = (1.0, 0.0);
    let turning = (0.3 / 0.1f32.hypot(0.3), 0.1 / 0.1f32.hypot(0.3));
    let near =
        |(l, a): (f32, f32), (el, ea): (f32, f32)| (l - el).abs() < 1e-4 && (a - ea).abs() < 1e-4;
    for &(l, a, t, bad) in &rows {
        // Keys act within a loop period (20 ms) and a frame (100 ms) of their time.
        if t < 0.75 {
            assert!(near((l, a), straight), "t {t}: {l} {a}");
        } else if t > 0.95 {
            assert!(near((l, a), turning), "t {t}: {l} {a}");
        }
        if !(0.95..=1.55).contains(&t) {
            assert!(!bad, "t {t} marked bad");
        } else if (1.05..1.45).contains(&t) {
            assert!(bad, "t {t} not marked bad");
        }
    }
    // Every row of the window is marked (above); a loaded machine may drop frames there, so
    // only require that the window has rows at all.
    let marked = rows.iter().filter(|r| r.3).count();
    let in_window = rows.iter().filter(|r| (1.05..1.45).contains(&r.2)).count();
    assert!(
        in_window >= 1 && marked >= in_window,
        "{marked} rows marked, {in_window} in the window"
    );
    assert!(
        stdout.contains(&format!("marked {marked} rows bad")),
        "{stdout}"
    );
    // Training reads it and skips exactly the rows marked bad.
    let read = data::read(&out, 1024).unwrap();
    assert_eq!(
        (read.len(), read.soft_deleted),
        (rows.len() - marked, marked)
    );
    // The wheels followed the keys: forward, then the right wheel faster; stopped at the end.
    emu.with(|e| {
        assert!(!e.echo());
        assert_eq!(e.garbage_lines(), 0);
        assert_eq!(e.speeds(), [0, 0]);
        let pairs: Vec<[i32; 2]> = e.history().iter().skip(1).step_by(2).copied().collect();
        assert!(pairs.iter().any(|&[l, r]| l > 0 && l == r), "{pairs:?}");
        assert!(pairs.iter().any(|&[l, r]| l > 0 && r > l), "{pairs:?}");
    });
    // Never over an earlier recording.
    let t = frames.to_str().unwrap();
    assert_one_error_line(
        &[
            (
                &[
                    "record",
                    "--camera",
                    t,
                    "--motor",
                    "none",
                    "--teleop",
                    &keys,
                    "--output",
                    out.to_str().unwrap(),
                ],
                "exists",
            ),
            (
                &[
                    "record", "--camera", t, "--motor", "none", "--teleop", "joystick", "--output",
                    "new.csv",
                ],
                "`joystick`",
            ),
            (
                &[
                    "record", "--camera", t, "--motor", "none", "--output", "new.csv",
                ],
                "needs a terminal",
            ),
            (
                &[
                    "record",
                    "--camera",
                    t,
                    "--motor",
                    "none",
                    "--teleop",
                    &keys,
                    "--output",
                    "new.csv",
                    "--bad-seconds",
                    "0",
                ],
                "--bad-seconds",
            ),
        ],
        &d,
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_killed_recording_keeps_all_but_the_last_second() {
    let d = scratch("record-kill");
    let (frames, _) = curve_frames(&d, 4);
    let keys = script(&d, "0 up\n");
    let out = d.join("run.csv");
    let args = record_args(&frames, Path::new("none"), &keys, &out);
    let mut child = spawn_record(&args, &d, Stdio::null());
    std::thread::sleep(Duration::from_millis(3500));
    kill_process(Pid::from_child(&child), Signal::KILL).unwrap();
    child.wait().unwrap();
    assert!(!out.exists(), "only a clean end renames the file");
    let text = std::fs::read_to_string(d.join("run.csv.part")).unwrap();
    let rows = rows(&text);
    // Killed 3.5 s after the start: with at most 1 s unsynced and up to 1 s of start-up on a
    // loaded machine, at least 1.5 s of rows are on disk, every one whole.
    let last = rows.last().map_or(0.0, |r| r.2);
    assert!(last >= 1.5, "last row at {last} s of {} rows", rows.len());
    assert!(rows.len() >= 12, "{} rows", rows.len());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_controller_fault_stops_the_recording_and_keeps_the_rows() {
    let d = scratch("record-fault");
    let (frames, _) = curve_frames(&d, 4);
    let (emu, port) = emulator::on_pty(Emulator::new()).unwrap();
    let keys = script(&d, "0 up\n");
    let out = d.join("run.csv");
    let args = record_args(&frames, &port, &keys, &out);
    let child = spawn_record(&args, &d, Stdio::piped());
    let give_up = std::time::Instant::now() + Duration::from_secs(30);
    while emu.with(|e| e.speeds()) == [0, 0] {
        assert!(
            std::time::Instant::now() < give_up,
            "the wheels never moved"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    emu.with(|e| e.set_faults(1));
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("motor controller fault: overheat"), "{err}");
    assert!(err.contains("run.csv"), "{err}");
    assert_eq!(emu.with(|e| e.speeds()), [0, 0], "motors stopped");
    // The rows up to the fault are kept under the real name.
    let rows = rows(&std::fs::read_to_string(&out).unwrap());
    assert!(rows.len() >= 3, "{} rows", rows.len());
    assert!(
        err.contains(&format!("recorded {} frames", rows.len())),
        "{err}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
