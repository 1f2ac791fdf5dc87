//! `trajguide drive` against the Roboteq emulator over a real pseudo-terminal: the real binary
//! opens the pty slave as its serial port, the emulator runs on the master in this process
//! (in real time, so its watchdog trips on its own), and the test reads the emulated wheels.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{curve_frames, scratch, trajguide, tree};
use rustix::process::{Pid, Signal, kill_process};
use trajguide_hal_mock::emulator::{self, Emulator, EmulatorThread};

type Emu = EmulatorThread<std::fs::File>;

/// One test of this file at a time. Each runs `drive` against the emulator in real time, and
/// the fault-latency and ramp checks measure wall-clock time: nine drives at once on a 2-core
/// machine, beside the rest of the suite, made the fault-to-stop time pass its 300 ms limit
/// (308 ms once in CI; 142–206 ms when the tests run alone, `docs/roboteq.md`).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static PTY: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A test that failed while holding it leaves it poisoned; the next one may still run.
    PTY.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn emulate() -> (Emu, PathBuf) {
    emulator::on_pty(Emulator::new()).expect("pty emulator")
}

/// The commanded (channel 1, channel 2) speeds after each complete wheel command: the driver
/// sends both channels per command, so every second history entry is a whole command.
fn commands(e: &Emulator) -> Vec<[i32; 2]> {
    e.history().iter().skip(1).step_by(2).copied().collect()
}

fn moving(e: &mut Emulator) -> bool {
    e.speeds().iter().all(|&s| s > 0)
}

/// Polls `cond` until it holds; panics naming `what` after `secs`.
fn wait_until(secs: u64, what: &str, mut cond: impl FnMut() -> bool) {
    let give_up = Instant::now() + Duration::from_secs(secs);
    while !cond() {
        assert!(Instant::now() < give_up, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A `drive` run in the background, killed if the test fails before it ends.
struct Drive(Option<Child>);

impl Drive {
    fn spawn(args: &[String], dir: &Path) -> Drive {
        let child = Command::new(env!("CARGO_BIN_EXE_trajguide"))
            .args(args)
            .current_dir(dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start trajguide drive");
        Drive(Some(child))
    }

    fn signal(&self, signal: Signal) {
        let child = self.0.as_ref().expect("running");
        kill_process(Pid::from_child(child), signal).expect("signal the drive");
    }

    /// Waits for the end (at most `secs`).
    fn finish(mut self, secs: u64) -> Output {
        let mut child = self.0.take().expect("running");
        let give_up = Instant::now() + Duration::from_secs(secs);
        while child.try_wait().expect("wait").is_none() {
            if Instant::now() > give_up {
                let _ = child.kill();
                panic!("drive did not end within {secs} s");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        child.wait_with_output().expect("drive output")
    }
}

impl Drop for Drive {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Frames of a left curve (looped by the long runs) and a robot.json without an acceleration
/// limit to speak of, so each frame's command shows at once.
fn setup(name: &str) -> (PathBuf, PathBuf, PathBuf, PathBuf) {
    let d = scratch(name);
    let (left, right) = curve_frames(&d, 5);
    let config = d.join("robot.json");
    std::fs::write(&config, br#"{"max_accel_rpm_s": 100000}"#).unwrap();
    (d, left, right, config)
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn replayed_curves_move_the_emulated_wheels_the_right_way() {
    let _serial = serial();
    let (d, left, right, config) = setup("pty-curves");
    for (frames, turns_left) in [(&left, true), (&right, false)] {
        let (emu, port) = emulate();
        let mut args = drive_args(frames, &port, &config);
        args.extend(["--fps".into(), "5".into()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = trajguide(&args, &d);
        let out = text(&o.stdout);
        assert!(o.status.success(), "{out}{}", text(&o.stderr));
        assert!(out.contains("stopped: camera: end of frames"), "{out}");
        emu.with(|e| {
            // Set up as the driver should, and never sent a line the controller refused.
            assert!(!e.echo());
            assert_eq!(e.watchdog_ms(), 500);
            assert_eq!(e.garbage_lines(), 0);
            assert_eq!(e.speeds(), [0, 0], "motors stopped at the end");
            let driven: Vec<_> = commands(e)
                .into_iter()
                .filter(|c| c.iter().any(|&s| s != 0))
                .collect();
            assert!(driven.len() >= 3, "{:?}", e.history());
            // Channel 1 is the left wheel by default.
            for &[l, r] in &driven {
                assert!(l > 0 && r > 0, "forward: {l} {r}");
                assert_eq!(r > l, turns_left, "curve direction: left {l}, right {r}");
            }
        });
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// Points `link` at `target`, replacing it in one rename.
fn relink(target: &Path, link: &Path) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

/// `drive` of the shipped MLP on `frames` with the controller on `port`.
fn drive_args(frames: &Path, port: &Path, config: &Path) -> Vec<String> {
    let mut args = vec!["drive", "--camera", frames.to_str().unwrap()];
    args.extend(["--motor", port.to_str().unwrap(), "--model", "mlp"]);
    let tree = tree();
    args.extend(["--tree", &tree, "--config", config.to_str().unwrap()]);
    args.into_iter().map(String::from).collect()
}

/// A drive looping `frames` at 10 fps until stopped.
fn long_run(frames: &Path, port: &Path, config: &Path, dir: &Path) -> Drive {
    long_run_at("10", frames, port, config, dir)
}

/// A drive looping `frames` at `fps` until stopped.
fn long_run_at(fps: &str, frames: &Path, port: &Path, config: &Path, dir: &Path) -> Drive {
    let mut args = drive_args(frames, port, config);
    args.extend(["--loop", "--fps", fps].map(String::from));
    Drive::spawn(&args, dir)
}

#[test]
fn a_port_that_goes_away_stops_the_run_until_it_returns() {
    let _serial = serial();
    let (d, left, _, config) = setup("pty-reconnect");
    // The port by a name that can be re-pointed, as a udev symlink would be.
    let link = d.join("ttyROBOT");
    let (first, pts) = emulate();
    relink(&pts, &link);
    let drive = long_run(&left, &link, &config, &d);
    wait_until(30, "the wheels to move", || first.with(moving));
    // Unplugged: the pty's master end closes.
    drop(first.stop().expect("emulator thread"));
    let (second, pts) = emulate();
    relink(&pts, &link);
    wait_until(30, "the wheels to move again on the new port", || {
        second.with(|e| !e.echo() && e.watchdog_ms() == 500 && moving(e))
    });
    drive.signal(Signal::INT);
    let o = drive.finish(20);
    let out = text(&o.stdout);
    assert!(o.status.success(), "{out}{}", text(&o.stderr));
    let lost = out.find("motor port lost").expect(&out);
    let back = out.find("motor port back").expect(&out);
    let stopped = out.find("stopped: interrupted").expect(&out);
    assert!(lost < back && back < stopped, "{out}");
    assert!(out.contains(link.to_str().unwrap()), "{out}");
    second.with(|e| {
        assert_eq!(e.speeds(), [0, 0], "stopped on Ctrl-C");
        assert_eq!(e.history().last(), Some(&[0, 0]));
        assert_eq!(e.garbage_lines(), 0);
    });
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_controller_watchdog_stops_a_frozen_loop() {
    let _serial = serial();
    let (d, left, _, config) = setup("pty-watchdog");
    let (emu, port) = emulate();
    let drive = long_run(&left, &port, &config, &d);
    wait_until(30, "the wheels to move", || emu.with(moving));
    assert_eq!(emu.with(|e| e.watchdog_trips()), 0);
    // The loop freezes: no more commands reach the controller.
    drive.signal(Signal::STOP);
    wait_until(10, "the watchdog to stop the motors", || {
        emu.with(|e| e.speeds() == [0, 0])
    });
    assert_eq!(emu.with(|e| e.watchdog_trips()), 1);
    // Thawed, it drives again; Ctrl-C then stops it for good.
    drive.signal(Signal::CONT);
    wait_until(30, "the wheels to move after the thaw", || emu.with(moving));
    drive.signal(Signal::INT);
    let o = drive.finish(20);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("stopped: interrupted"));
    assert_eq!(emu.with(|e| e.speeds()), [0, 0]);
    std::fs::remove_dir_all(&d).unwrap();
}

/// A name, what the controller does mid-run, and what the error must say.
type Case = (&'static str, fn(&mut Emulator), &'static [&'static str]);

#[test]
fn controller_faults_and_garbled_replies_stop_the_run_and_say_why() {
    let _serial = serial();
    let (d, left, _, config) = setup("pty-faults");
    let cases: [Case; 2] = [
        (
            "overheat",
            |e| e.set_faults(1),
            &["motor controller fault", "overheat"],
        ),
        (
            "three garbled replies in a row",
            |e| e.garble_next(3),
            &[
                "3 bad replies from the motor controller within 1000 ms",
                "motor controller's reply to",
            ],
        ),
    ];
    for (name, inject, want) in cases {
        let (emu, port) = emulate();
        let drive = long_run(&left, &port, &config, &d);
        wait_until(30, "the wheels to move", || emu.with(moving));
        emu.with(inject);
        let o = drive.finish(20);
        let (out, err) = (text(&o.stdout), text(&o.stderr));
        assert!(!o.status.success(), "{name}: {out}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert_eq!(err.lines().count(), 1, "{name}: {err}");
        for w in want {
            assert!(err.contains(w), "{name}: {err}");
        }
        assert!(
            err.starts_with("error: stopped on a fault"),
            "{name}: {err}"
        );
        assert_eq!(emu.with(|e| e.speeds()), [0, 0], "{name}: motors stopped");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// The robot's own acceleration limit (the default 120 RPM/s), not the others' 100000.
fn ramped(name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let (d, left, _, _) = setup(name);
    let config = d.join("ramped.json");
    // The default ramp; no slowing for the curve in view, so the wheels' targets are the
    // network's alone (the curve leaves these frames at the side).
    std::fs::write(&config, br#"{"ahead_gain": 0}"#).unwrap();
    (d, left, config)
}

/// The largest channel speed of the first command from `from` (a history index) on that
/// moves a wheel.
fn first_moving(e: &Emulator, from: usize) -> Option<i32> {
    let history = e.history();
    // Every command sets both channels: whole commands start at even indices.
    let start = (from.min(history.len()) + 1) & !1;
    history[start..]
        .iter()
        .skip(1)
        .step_by(2)
        .find(|c| c.iter().any(|&s| s != 0))
        .map(|c| c[0].abs().max(c[1].abs()))
}

/// The frame rate of the ramp tests: a frame every 50 ms, the loop's longest idle wait, so
/// every step has a new frame and the first step after a restart follows the line at once
/// (at 10 fps it may first stop for want of a frame, which would hide a jump).
const RAMP_FPS: &str = "20";

/// The largest first step of a ramp from standstill: 120 RPM/s times twice the 50 ms step
/// period (slack for a loaded test machine), rounded up. The first step itself depends on
/// when the loop's next step falls (4 to 12 RPM measured at start-up), so the tests hold
/// start-up and restart to this same bound rather than to each other. A jump is far above
/// it: the targets of these frames are about 30 and 43 RPM, and the tests freeze or unplug
/// above 25.
const FIRST_RAMP_STEP_RPM: i32 = 13;

#[test]
fn after_a_reconnect_the_wheels_ramp_up_as_at_start_up_and_setup_runs_once() {
    let _serial = serial();
    let (d, left, config) = ramped("pty-reconnect-ramp");
    let link = d.join("ttyROBOT");
    let (first, pts) = emulate();
    relink(&pts, &link);
    let drive = long_run_at(RAMP_FPS, &left, &link, &config, &d);
    // Up to speed: well past the first ramp steps.
    wait_until(30, "the wheels to pass 25 RPM", || {
        first.with(|e| e.speeds().iter().all(|&s| s > 25))
    });
    let start_step = first.with(|e| first_moving(e, 0)).expect("moved");
    drop(first.stop().expect("emulator thread"));
    // Unplugged for 0.2 s; the port reopens within `stale_s` (0.6 s) of the last frame, so
    // the guide resumes following at once rather than after a stale-frame stop.
    std::thread::sleep(Duration::from_millis(200));
    let (second, pts) = emulate();
    relink(&pts, &link);
    wait_until(30, "the wheels to move again on the new port", || {
        second.with(moving)
    });
    // Let it drive a while: a second setup would come now.
    std::thread::sleep(Duration::from_millis(500));
    drive.signal(Signal::INT);
    let o = drive.finish(20);
    let out = text(&o.stdout);
    assert!(o.status.success(), "{out}{}", text(&o.stderr));
    second.with(|e| {
        let after = first_moving(e, 0).expect("moved");
        assert!(
            start_step <= FIRST_RAMP_STEP_RPM,
            "at start-up {start_step} RPM"
        );
        assert!(
            after <= FIRST_RAMP_STEP_RPM,
            "first command after the reconnect {after} RPM, at start-up {start_step} RPM: {:?}",
            &e.history()[..e.history().len().min(20)]
        );
        eprintln!(
            "first moving command: {start_step} RPM at start-up, {after} after the reconnect"
        );
        assert_eq!(e.commands_received("^ECHOF"), 1, "set up once");
        assert_eq!(e.commands_received("^RWD"), 1, "set up once");
    });
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn after_a_freeze_the_wheels_ramp_up_as_at_start_up() {
    let _serial = serial();
    let (d, left, config) = ramped("pty-freeze-ramp");
    let (emu, port) = emulate();
    let drive = long_run_at(RAMP_FPS, &left, &port, &config, &d);
    wait_until(30, "the wheels to pass 25 RPM", || {
        emu.with(|e| e.speeds().iter().all(|&s| s > 25))
    });
    let start_step = emu.with(|e| first_moving(e, 0)).expect("moved");
    drive.signal(Signal::STOP);
    wait_until(10, "the watchdog to stop the motors", || {
        emu.with(|e| e.speeds() == [0, 0])
    });
    // Thawed at once: within `stale_s` (0.6 s) of the last frame, so only the freeze itself
    // can tell the guide the wheels stopped.
    let frozen_at = emu.with(|e| e.history().len());
    drive.signal(Signal::CONT);
    wait_until(30, "the wheels to move after the thaw", || emu.with(moving));
    drive.signal(Signal::INT);
    let o = drive.finish(20);
    assert!(o.status.success(), "{}", text(&o.stderr));
    emu.with(|e| {
        let after = first_moving(e, frozen_at).expect("moved");
        assert!(
            start_step <= FIRST_RAMP_STEP_RPM,
            "at start-up {start_step} RPM"
        );
        assert!(
            after <= FIRST_RAMP_STEP_RPM,
            "first command after the freeze {after} RPM, at start-up {start_step} RPM: {:?}",
            &e.history()[frozen_at..(frozen_at + 20).min(e.history().len())]
        );
        eprintln!("first moving command: {start_step} RPM at start-up, {after} after the freeze");
        assert_eq!(e.watchdog_trips(), 1);
    });
    std::fs::remove_dir_all(&d).unwrap();
}

/// The number before " bad motor controller replies" in the summary.
fn bad_replies_in(out: &str) -> usize {
    let at = out.find(" bad motor controller replies").expect(out);
    let digits: String = out[..at]
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .collect();
    digits.chars().rev().collect::<String>().parse().expect(out)
}

#[test]
fn one_garbled_reply_in_fifty_is_survived() {
    let _serial = serial();
    let (d, left, _, config) = setup("pty-noisy");
    let (emu, port) = emulate();
    emu.with(|e| e.garble_every(50));
    let mut args = drive_args(&left, &port, &config);
    args.extend(["--loop", "--fps", "10", "--frames", "30"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = trajguide(&args, &d);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    assert!(out.contains("stopped: --frames 30 reached"), "{out}");
    let garbled = emu.with(|e| e.garbled_replies());
    assert!(garbled >= 2, "only {garbled} garbled in a 3 s run");
    eprintln!("garbled replies survived: {garbled} in a 3 s run");
    // Each garbled reply was counted and told (one may have hit the final stop, which is
    // retried rather than counted).
    let counted = bad_replies_in(&out);
    assert!(
        counted + 1 >= garbled && counted <= garbled,
        "{counted} of {garbled}: {out}"
    );
    assert_eq!(
        out.matches(": counted, driving on").count(),
        counted,
        "{out}"
    );
    emu.with(|e| {
        assert_eq!(e.speeds(), [0, 0], "stopped at the end");
        assert!(
            commands(e)
                .iter()
                .filter(|c| c.iter().all(|&s| s > 0))
                .count()
                >= 20
        );
    });
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_controller_fault_stops_the_motors_at_the_next_step() {
    let _serial = serial();
    let (d, left, _, config) = setup("pty-fault-latency");
    let (emu, port) = emulate();
    let log = d.join("run.jsonl");
    let mut args = drive_args(&left, &port, &config);
    args.extend(["--loop", "--fps", "10", "--log", log.to_str().unwrap()].map(String::from));
    let drive = Drive::spawn(&args, &d);
    wait_until(30, "the wheels to move and ?T to be asked", || {
        emu.with(|e| moving(e) && e.commands_received("?T") >= 1)
    });
    // Just after a `?FF` was answered: the worst moment, the whole polling period ahead.
    let asked = emu.with(|e| e.commands_received("?FF"));
    let give_up = Instant::now() + Duration::from_secs(5);
    let set_at = loop {
        let now = emu.with(|e| {
            (e.commands_received("?FF") > asked).then(|| {
                e.set_faults(1);
                Instant::now()
            })
        });
        if let Some(t) = now {
            break t;
        }
        assert!(Instant::now() < give_up, "no further ?FF");
        std::thread::sleep(Duration::from_millis(1));
    };
    // The next `?FF` is answered with the fault: count the wheel commands from then on.
    let commands_at_answer = loop {
        let n = emu
            .with(|e| (e.commands_received("?FF") > asked + 1).then(|| e.commands_received("!S")));
        if let Some(n) = n {
            break n;
        }
        assert!(
            set_at.elapsed() < Duration::from_secs(5),
            "no ?FF after the fault"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    assert!(commands_at_answer > 0, "the wheels were not driven with !S");
    let (stopped_after, commands_after) = loop {
        if let Some(n) = emu.with(|e| (e.speeds() == [0, 0]).then(|| e.commands_received("!S"))) {
            break (set_at.elapsed(), n - commands_at_answer);
        }
        assert!(set_at.elapsed() < Duration::from_secs(5), "never stopped");
        std::thread::sleep(Duration::from_millis(1));
    };
    let o = drive.finish(20);
    let err = text(&o.stderr);
    assert!(
        err.contains("stopped on a fault") && err.contains("overheat"),
        "{err}"
    );
    // The mechanism, whatever the machine's load: the stop comes at the step that reads the
    // answer, so at most the wheel command of the step under way when it arrived (and one
    // more, if it arrived just after that step's read) goes out before it.
    assert!(
        commands_after <= 2,
        "{commands_after} wheel commands after the fault's ?FF answer before the stop"
    );
    // The time, which a loaded CI machine stretches: 142-206 ms when measured alone
    // (docs/roboteq.md); a second is the bound this test can hold on 2 busy cores.
    assert!(
        stopped_after <= Duration::from_secs(1),
        "stopped {stopped_after:?} after the fault"
    );
    eprintln!(
        "fault to stopped motors: {stopped_after:?}, {commands_after} wheel commands after the answer"
    );
    // ?A and ?T are asked and logged.
    emu.with(|e| assert!(e.commands_received("?A") >= 1 && e.commands_received("?T") >= 1));
    let logged = std::fs::read_to_string(&log).unwrap();
    let last: serde_json::Value = serde_json::from_str(logged.lines().last().unwrap()).unwrap();
    assert_eq!(
        last["temperatures_c"],
        serde_json::json!([31, 28, 29]),
        "{last}"
    );
    assert_eq!(last["amps_left"], serde_json::json!(0.0), "{last}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_late_reply_is_survived() {
    let _serial = serial();
    let (d, left, _, _) = setup("pty-late");
    // A reply 200 ms late costs one to four bad replies (its own timeout, and those of the
    // resynchronisations until it comes, depending on when the loop steps): allow five.
    let config = d.join("late.json");
    std::fs::write(
        &config,
        br#"{"max_accel_rpm_s": 100000, "motor": {"bad_replies": 5}}"#,
    )
    .unwrap();
    let (emu, port) = emulate();
    let mut args = drive_args(&left, &port, &config);
    args.extend(["--loop", "--fps", "10", "--frames", "20"].map(String::from));
    let drive = Drive::spawn(&args, &d);
    wait_until(30, "the wheels to move", || emu.with(moving));
    // 200 ms late, four times the 50 ms reply timeout; everything after it waits too.
    emu.with(|e| e.delay_next_reply(200));
    let o = drive.finish(20);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{out}{err}");
    assert!(out.contains("stopped: --frames 20 reached"), "{out}");
    assert!(out.contains("in time: counted, driving on"), "{out}");
    let counted = bad_replies_in(&out);
    assert!((1..5).contains(&counted), "{counted}: {out}");
    eprintln!("a 200 ms late reply: {counted} bad replies counted");
    assert_eq!(emu.with(|e| e.speeds()), [0, 0]);
    std::fs::remove_dir_all(&d).unwrap();
}
