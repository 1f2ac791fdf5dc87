//! The driver as the guide's `Drive`: replies collected a cycle late, bad replies counted
//! within a window, fault flags, and a whole `Guide::step` over the scripted port.

use super::*;

#[test]
fn drive_collects_the_previous_cycles_replies() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r")
        .bytes(b"+\r+\r")
        .after_write(b"!S 2 -20\r")
        .bytes(b"-\r+\r");
    let mut d = driver(port, Config::default());
    d.set_wheels(wheels(10.0, 20.0), T0).unwrap();
    d.set_wheels(wheels(10.0, -20.0), at(33)).unwrap();
    // The rejection of the second cycle's first command surfaces in the third cycle.
    let e = d.set_wheels(wheels(0.0, 0.0), at(66)).unwrap_err();
    assert_eq!(e, Error::Rejected(speed(Channel::One, 10)));
    assert_eq!(
        d.serial().written(),
        b"!S 1 10\r!S 2 20\r!S 1 10\r!S 2 -20\r"
    );
    // The guide then stops: `!MS` for both channels.
    d.stop(at(66)).unwrap();
    assert!(d.serial().written().ends_with(b"!S 2 -20\r!MS 1\r!MS 2\r"));
}

#[test]
fn a_silent_controller_is_unreliable_after_three_timeouts_then_still_stops() {
    let mut d = driver(ScriptedSerial::new(), Config::default());
    // One cycle every 33 ms. The first timeout (the first `!S`, sent at 0) is seen at 66 and
    // survived: the driver resynchronises with `~RWD`, which times out at 116 (seen at 132)
    // and again at 182 (seen at 198): three bad replies within 1 s.
    let mut failed = None;
    for k in 0..10 {
        if let Err(e) = d.set_wheels(wheels(5.0, 5.0), at(33 * k)) {
            failed = Some((33 * k, e));
            break;
        }
    }
    let (t, e) = failed.expect("never failed");
    assert_eq!(t, 198);
    let sync = Command::Query(Query::Watchdog);
    assert_eq!(
        e,
        Error::Unreliable {
            count: 3,
            window_ms: 1000,
            last: BadReply::Timeout(sync)
        }
    );
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert_eq!(
        e.to_string(),
        "3 bad replies from the motor controller within 1000 ms, the last: motor controller \
         did not answer `~RWD` in time"
    );
    assert_eq!(d.bad_replies(), 3);
    assert_eq!(d.stop(at(198)), Ok(()));
    assert!(d.serial().written().ends_with(b"!MS 1\r!MS 2\r"));
}

#[test]
fn drive_survives_a_garbled_reply_and_stays_in_step() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r")
        .bytes(b"\x7f#+\r+\r")
        .after_write(b"!S 2 21\r")
        .bytes(b"+\r+\r");
    let mut d = driver(port, Config::default());
    d.set_wheels(wheels(10.0, 20.0), T0).unwrap();
    d.set_wheels(wheels(10.0, 21.0), at(33)).unwrap();
    assert_eq!(d.bad_replies(), 1);
    assert_eq!(
        d.last_bad_reply(),
        Some(BadReply::Reply(
            speed(Channel::One, 10),
            ReplyError::Unrecognised
        ))
    );
    // The garbled line answered its own command: the second reply still matched, and no
    // resynchronisation was needed.
    d.set_wheels(wheels(10.0, 22.0), at(66)).unwrap();
    assert_eq!(d.bad_replies(), 1);
    assert_eq!(d.outstanding(), 2);
    assert!(!d.serial().written().windows(4).any(|w| w == b"~RWD"));
}

#[test]
fn three_garbled_replies_in_a_row_are_unreliable() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r")
        .bytes(b"\x7f#+\r\x7f#+\r")
        .after_write(b"!S 2 21\r")
        .bytes(b"\x7f#+\r+\r");
    let mut config = Config::default();
    config.bad_reply_window_ms = 100;
    let mut d = driver(port, config);
    d.set_wheels(wheels(10.0, 20.0), T0).unwrap();
    d.set_wheels(wheels(10.0, 21.0), at(33)).unwrap();
    assert_eq!(d.bad_replies(), 2);
    let e = d.set_wheels(wheels(10.0, 22.0), at(66)).unwrap_err();
    assert_eq!(
        e,
        Error::Unreliable {
            count: 3,
            window_ms: 100,
            last: BadReply::Reply(speed(Channel::One, 10), ReplyError::Unrecognised)
        }
    );
}

#[test]
fn bad_replies_further_apart_than_the_window_are_survived() {
    let mut config = Config::default();
    config.bad_reply_window_ms = 100;
    let mut port = ScriptedSerial::new();
    for k in 0..6 {
        // Cycle k sends `!S 2 <k>`: its first reply garbled, the second fine.
        let trigger = format!("!S 2 {k}\r");
        port.after_write(trigger.as_bytes()).bytes(b"\x7f#+\r+\r");
    }
    let mut d = driver(port, config);
    // One bad reply every 60 ms: at most two within any 100 ms.
    for k in 0..7u64 {
        let r = d.set_wheels(wheels(1.0, k as f32), at(60 * k));
        assert_eq!(r, Ok(()), "cycle {k}");
    }
    assert_eq!(d.bad_replies(), 6);
}

#[test]
fn drive_turns_fault_flags_into_a_fault() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"?FF\r").bytes(b"FF=1\r");
    let mut d = driver(port, Config::default());
    d.query(Query::Faults, T0).unwrap();
    let e = d.set_wheels(wheels(5.0, 5.0), at(1)).unwrap_err();
    assert_eq!(e, Error::Fault(FaultFlags::OVERHEAT));
    assert_eq!(e.kind(), ErrorKind::Fault);
    assert_eq!(e.to_string(), "motor controller fault: overheat");
    assert_eq!(d.serial().written(), b"?FF\r");
}

#[test]
fn guide_step_drives_the_controller() {
    use trajguide_core::control::RobotConfig;
    use trajguide_core::control::baseline::Baseline;
    use trajguide_core::guide::Guide;
    use trajguide_core::tree::Follow;
    use trajguide_core::{PixelFormat, TreeSet};
    use trajguide_hal_mock::{MockPin, ScriptedCamera, Shot};

    let trees = TreeSet::from_json(
        br#"{"name": "yellow", "nodes": [
        {"channel": "s", "le": 90, "left": 1, "right": 2},
        {"line": false},
        {"channel": "v", "le": 85, "left": 3, "right": 4},
        {"line": false},
        {"line": true}]}"#,
    )
    .unwrap();
    let (w, h) = (64, 48);
    let mut data = Vec::new();
    for _ in 0..h {
        for c in 0..w {
            let on = (28..36).contains(&c);
            data.extend_from_slice(if on { &[220, 230, 40] } else { &[90, 90, 90] });
        }
    }
    let mut guide: Guide<Baseline, 64, 1, 5> = Guide::new(
        trajguide_core::Config::new(),
        trees,
        Follow::Index(0),
        Baseline::default(),
        RobotConfig::default(),
    );
    let mut camera = ScriptedCamera::default();
    let mut estop = MockPin::default();
    let mut d = driver(ScriptedSerial::new(), Config::default());
    let mut sent = Vec::new();
    for i in 0..3u64 {
        let now = at(100 * i);
        camera.push(Shot::Frame {
            data: data.clone(),
            width: w,
            height: h,
            format: PixelFormat::Rgb888,
            at: now,
        });
        let before = d.serial().written().len();
        let report = guide.step(now, &mut camera, &mut d, &mut estop);
        assert!(report.new_frame && report.direction.is_some(), "{report:?}");
        let c = report.command;
        let expected = format!(
            "!S 1 {}\r!S 2 {}\r",
            c.left_rpm.round() as i32,
            c.right_rpm.round() as i32
        );
        assert_eq!(&d.serial().written()[before..], expected.as_bytes());
        sent.push(c);
        // The controller accepts both.
        d.serial_mut()
            .after_write(expected.as_bytes())
            .bytes(b"+\r+\r");
    }
    // The wheels really move: the last command is not zero.
    assert!(!sent[2].is_stopped(), "{sent:?}");
}
