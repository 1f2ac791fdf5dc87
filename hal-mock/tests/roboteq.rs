//! The Roboteq driver against a scripted serial port: the exact bytes it sends, and what it
//! makes of every kind of reply — accepted, rejected, echoed, garbled, cut off, late, absent.

use embedded_hal_nb::serial::ErrorKind as SerialKind;
use proptest::prelude::*;
use trajguide_core::hal::{Drive, Error as _, ErrorKind, Instant, WheelSpeeds};
use trajguide_core::roboteq::{
    BadReply, Channel, Command, Config, Error, FaultFlags, MaxRpm, MotorAmps, Query, ReplyError,
    Response, Roboteq, Voltages, WheelCommand, parse_line,
};
use trajguide_hal_mock::ScriptedSerial;

type Driver = Roboteq<ScriptedSerial>;
type Outcome = Result<Response, Error<SerialKind>>;

const T0: Instant = Instant(5_000_000);

/// `ms` milliseconds after T0.
fn at(ms: u64) -> Instant {
    Instant(T0.0 + ms * 1000)
}

fn wheels(left_rpm: f32, right_rpm: f32) -> WheelSpeeds {
    WheelSpeeds {
        left_rpm,
        right_rpm,
    }
}

fn driver(serial: ScriptedSerial, config: Config) -> Driver {
    Roboteq::new(serial, config)
}

/// Polls at `now` until nothing more completes; every outcome in order.
fn drain(d: &mut Driver, now: Instant) -> Vec<Outcome> {
    let mut out = Vec::new();
    for _ in 0..64 {
        match d.poll(now) {
            Ok(r) => out.push(Ok(r)),
            Err(nb::Error::Other(e)) => out.push(Err(e)),
            Err(nb::Error::WouldBlock) => return out,
        }
    }
    panic!("poll never settled: {out:?}");
}

/// The one outcome of polling at `now`.
fn one(d: &mut Driver, now: Instant) -> Outcome {
    let mut all = drain(d, now);
    assert_eq!(all.len(), 1, "{all:?}");
    all.remove(0)
}

fn accepted(commands: &[Command]) -> Vec<Outcome> {
    commands
        .iter()
        .map(|&c| Ok(Response::Accepted(c)))
        .collect()
}

fn speed(channel: Channel, rpm: i32) -> Command {
    Command::Speed { channel, rpm }
}

/// The bytes sent for `speeds` under `config` (each `+`-acknowledged).
fn sent_for(config: Config, speeds: WheelSpeeds) -> Vec<u8> {
    let mut d = driver(ScriptedSerial::new(), config);
    d.set_wheels(speeds, T0).unwrap();
    d.serial().written().to_vec()
}

// --- setup -----------------------------------------------------------------------------------

#[test]
fn setup_turns_echo_off_and_arms_the_watchdog() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"^ECHOF 1\r")
        .bytes(b"+\r")
        .after_write(b"^RWD 500\r")
        .bytes(b"+\r");
    let mut d = driver(port, Config::default());
    d.setup(T0).unwrap();
    assert_eq!(d.serial().written(), b"^ECHOF 1\r^RWD 500\r");
    assert_eq!(d.outstanding(), 2);
    assert_eq!(
        drain(&mut d, at(1)),
        accepted(&[Command::EchoOff, Command::Watchdog { ms: 500 }])
    );
    assert!(d.is_idle() && d.serial().is_drained());
}

#[test]
fn setup_with_echo_on_reads_max_rpm_per_side() {
    let mut config = Config::default();
    config.watchdog_ms = 200;
    config.read_max_rpm = true;
    config.left_channel = Channel::Two;
    let mut port = ScriptedSerial::new();
    // Echo is still on for the command that turns it off.
    port.after_write(b"^ECHOF 1\r")
        .bytes(b"^ECHOF 1\r+\r")
        .after_write(b"^RWD 200\r")
        .bytes(b"+\r")
        .after_write(b"~MXRPM\r")
        .bytes(b"MXRPM=2500:3500\r");
    let mut d = driver(port, config);
    d.setup(T0).unwrap();
    assert_eq!(d.serial().written(), b"^ECHOF 1\r^RWD 200\r~MXRPM\r");
    let max = MaxRpm {
        left: 3500,
        right: 2500,
    };
    let mut expected = accepted(&[Command::EchoOff, Command::Watchdog { ms: 200 }]);
    expected.push(Ok(Response::MaxRpm(max)));
    assert_eq!(drain(&mut d, at(2)), expected);
    assert_eq!(d.config().max_rpm, max);
}

#[test]
fn echo_on_throughout() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 -5\r")
        .bytes(b"!S 1 7\r+\r!S 2 -5\r+\r")
        .after_write(b"?FF\r")
        .bytes(b"?FF\rFF=0\r");
    let mut d = driver(port, Config::default());
    d.set_wheels(wheels(7.0, -5.0), T0).unwrap();
    d.query(Query::Faults, T0).unwrap();
    let mut expected = accepted(&[speed(Channel::One, 7), speed(Channel::Two, -5)]);
    expected.push(Ok(Response::Faults(FaultFlags::NONE)));
    assert_eq!(drain(&mut d, at(1)), expected);
}

// --- wheel commands --------------------------------------------------------------------------

#[test]
fn speed_per_channel_rounds_to_nearest() {
    let bytes = sent_for(Config::default(), wheels(100.4, -50.6));
    assert_eq!(bytes, b"!S 1 100\r!S 2 -51\r");
    let bytes = sent_for(Config::default(), wheels(0.5, -0.49));
    assert_eq!(bytes, b"!S 1 1\r!S 2 0\r");
}

#[test]
fn channel_mapping_and_inversion() {
    let mut config = Config::default();
    config.left_channel = Channel::Two;
    config.invert_right = true;
    // Channel 1 is the right wheel, inverted; channel 2 the left.
    assert_eq!(sent_for(config, wheels(30.0, 40.0)), b"!S 1 -40\r!S 2 30\r");
    config.left_channel = Channel::One;
    config.invert_left = true;
    config.invert_right = false;
    assert_eq!(sent_for(config, wheels(30.0, 40.0)), b"!S 1 -30\r!S 2 40\r");
}

#[test]
fn speeds_are_clamped_to_each_sides_max_rpm() {
    let mut config = Config::default();
    config.max_rpm = MaxRpm {
        left: 100,
        right: 200,
    };
    assert_eq!(
        sent_for(config, wheels(1000.0, -1e9)),
        b"!S 1 100\r!S 2 -200\r"
    );
    assert_eq!(
        sent_for(config, wheels(f32::NEG_INFINITY, f32::INFINITY)),
        b"!S 1 -100\r!S 2 200\r"
    );
}

#[test]
fn go_is_a_fraction_of_max_rpm_and_clamped() {
    let mut config = Config::default();
    config.command = WheelCommand::Go;
    assert_eq!(
        sent_for(config, wheels(1500.0, -3000.0)),
        b"!G 1 500\r!G 2 -1000\r"
    );
    assert_eq!(
        sent_for(config, wheels(9000.0, 1.0)),
        b"!G 1 1000\r!G 2 0\r"
    );
    config.max_rpm = MaxRpm { left: 0, right: 10 };
    assert_eq!(sent_for(config, wheels(50.0, 5.0)), b"!G 1 0\r!G 2 500\r");
}

#[test]
fn multi_sends_both_channels_in_one_command() {
    let mut config = Config::default();
    config.command = WheelCommand::Multi;
    config.left_channel = Channel::Two;
    config.invert_left = true;
    // Channel 1 = right = 600 / 3000; channel 2 = left, inverted.
    assert_eq!(sent_for(config, wheels(300.0, 600.0)), b"!M 200 -100\r");
    assert_eq!(sent_for(config, wheels(-1e6, 1e6)), b"!M 1000 1000\r");

    let mut port = ScriptedSerial::new();
    port.after_write(b"!M 0 0\r").bytes(b"+\r");
    let mut d = driver(port, config);
    d.set_wheels(WheelSpeeds::ZERO, T0).unwrap();
    assert_eq!(d.outstanding(), 1);
    assert_eq!(
        one(&mut d, at(1)),
        Ok(Response::Accepted(Command::Multi { ch1: 0, ch2: 0 }))
    );
}

#[test]
fn nan_speed_is_refused_and_nothing_is_sent() {
    let mut d = driver(ScriptedSerial::new(), Config::default());
    assert_eq!(
        d.set_wheels(wheels(f32::NAN, 0.0), T0),
        Err(Error::InvalidSpeed)
    );
    assert_eq!(
        d.set_wheels(wheels(1.0, f32::NAN), T0),
        Err(Error::InvalidSpeed)
    );
    assert!(d.serial().written().is_empty() && d.is_idle());
}

#[test]
fn emergency_stop_release_and_stops() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!EX\r")
        .bytes(b"+\r")
        .after_write(b"!MG\r")
        .bytes(b"+\r")
        .after_write(b"!MS 2\r")
        .bytes(b"+\r+\r")
        .after_write(b"!MS 2\r")
        .bytes(b"+\r");
    let mut d = driver(port, Config::default());
    d.emergency_stop(T0).unwrap();
    d.release_emergency_stop(T0).unwrap();
    d.stop_all(T0).unwrap();
    d.send(Command::Stop(Channel::Two), T0).unwrap();
    assert_eq!(d.serial().written(), b"!EX\r!MG\r!MS 1\r!MS 2\r!MS 2\r");
    assert_eq!(
        drain(&mut d, at(1)),
        accepted(&[
            Command::EmergencyStop,
            Command::Release,
            Command::Stop(Channel::One),
            Command::Stop(Channel::Two),
            Command::Stop(Channel::Two),
        ])
    );
}

// --- queries ---------------------------------------------------------------------------------

/// Sends `query` under `config`, answers `reply` (echo included if wanted), returns the outcome.
fn ask(config: Config, query: Query, reply: &[u8]) -> (Outcome, Driver) {
    let mut port = ScriptedSerial::new();
    let text = Command::Query(query).encode();
    port.after_write(text.as_bytes()).bytes(reply);
    let mut d = driver(port, config);
    d.query(query, T0).unwrap();
    assert_eq!(d.serial().written(), text.as_bytes());
    let outcome = one(&mut d, at(3));
    (outcome, d)
}

#[test]
fn query_bytes() {
    let cases = [
        (Query::Speeds, &b"?S\r"[..]),
        (Query::MotorAmps, b"?A\r"),
        (Query::Volts, b"?V\r"),
        (Query::Temperatures, b"?T\r"),
        (Query::Faults, b"?FF\r"),
        (Query::MaxRpm, b"~MXRPM\r"),
        (Query::Watchdog, b"~RWD\r"),
    ];
    for (query, bytes) in cases {
        assert_eq!(Command::Query(query).encode().as_bytes(), bytes);
    }
}

#[test]
fn encoder_speeds_per_side_with_inversion_undone() {
    let (r, d) = ask(Config::default(), Query::Speeds, b"S=120:-30\r");
    assert_eq!(r, Ok(Response::Speeds(wheels(120.0, -30.0))));
    assert_eq!(d.telemetry().speeds, Some(wheels(120.0, -30.0)));

    let mut config = Config::default();
    config.left_channel = Channel::Two;
    config.invert_left = true;
    let (r, _) = ask(config, Query::Speeds, b"?S\rS=120:-30\r");
    assert_eq!(r, Ok(Response::Speeds(wheels(30.0, 120.0))));
}

#[test]
fn motor_amps_volts_temperatures() {
    let (r, d) = ask(Config::default(), Query::MotorAmps, b"A=52:-8\r");
    let amps = MotorAmps {
        left: 5.2,
        right: -0.8,
    };
    assert_eq!(r, Ok(Response::MotorAmps(amps)));
    assert_eq!(d.telemetry().motor_amps, Some(amps));

    let (r, _) = ask(Config::default(), Query::Volts, b"?V\rV=135:240:5000\r");
    let volts = Voltages {
        internal: 13.5,
        battery: 24.0,
        five_volt: Some(5.0),
    };
    assert_eq!(r, Ok(Response::Volts(volts)));
    let (r, _) = ask(Config::default(), Query::Volts, b"V=121:118\r");
    let Ok(Response::Volts(v)) = r else {
        panic!("{r:?}")
    };
    assert_eq!((v.internal, v.battery, v.five_volt), (12.1, 11.8, None));

    let (r, d) = ask(Config::default(), Query::Temperatures, b"T=31:28:-2\r");
    let Ok(Response::Temperatures(t)) = r else {
        panic!("{r:?}")
    };
    assert_eq!(t.celsius(), &[31, 28, -2]);
    assert_eq!(
        d.telemetry().temperatures.map(|t| t.celsius().len()),
        Some(3)
    );
}

#[test]
fn fault_flags_decode() {
    let (r, d) = ask(Config::default(), Query::Faults, b"FF=24\r");
    let flags = FaultFlags::SHORT.union(FaultFlags::EMERGENCY_STOP);
    assert_eq!(r, Ok(Response::Faults(flags)));
    assert!(!flags.contains(FaultFlags::OVERHEAT));
    assert_eq!(d.telemetry().faults, Some(flags));
    let (r, _) = ask(Config::default(), Query::Faults, b"FF=255\r");
    let Ok(Response::Faults(all)) = r else {
        panic!("{r:?}")
    };
    assert!(all.contains(FaultFlags::DEFAULT_CONFIG) && all.contains(FaultFlags::MOSFET));
}

#[test]
fn answers_that_do_not_fit_the_query_are_unexpected() {
    let speeds = Command::Query(Query::Speeds);
    let cases: [(Query, &[u8]); 8] = [
        (Query::Speeds, b"+\r"),
        (Query::Speeds, b"A=1:2\r"),
        (Query::Speeds, b"S=120\r"),
        (Query::Speeds, b"S=1:2:3\r"),
        (Query::Faults, b"FF=256\r"),
        (Query::Faults, b"FF=-1\r"),
        (Query::MaxRpm, b"MXRPM=0:3000\r"),
        (Query::Volts, b"V=120\r"),
    ];
    for (query, reply) in cases {
        let (r, d) = ask(Config::default(), query, reply);
        assert_eq!(
            r,
            Err(Error::Unexpected(Command::Query(query))),
            "{reply:?}"
        );
        // Out of step: the driver resynchronises with `~RWD`.
        assert_eq!(d.outstanding(), 1);
        assert!(d.serial().written().ends_with(b"~RWD\r"));
    }
    // Values to a command, an echo of another command.
    let mut port = ScriptedSerial::new();
    port.after_write(b"!MS 2\r").bytes(b"S=1:2\r");
    let mut d = driver(port, Config::default());
    d.stop_all(T0).unwrap();
    let e = one(&mut d, at(1)).unwrap_err();
    assert_eq!(e, Error::Unexpected(Command::Stop(Channel::One)));
    assert_eq!(e.kind(), ErrorKind::Protocol);
    // After a lost sync the second reply is not waited for: `~RWD` is.
    assert_eq!(d.outstanding(), 1);
    assert!(d.serial().written().ends_with(b"!MS 2\r~RWD\r"));
    let (r, _) = ask(Config::default(), Query::Speeds, b"!G 1 5\rS=1:2\r");
    assert_eq!(r, Err(Error::Unexpected(speeds)));
}

// --- rejection, garbage, truncation, timeout --------------------------------------------------

#[test]
fn rejection_is_typed_and_keeps_later_replies_in_order() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r").bytes(b"-\r+\r");
    let mut d = driver(port, Config::default());
    d.set_wheels(wheels(10.0, 20.0), T0).unwrap();
    let got = drain(&mut d, at(1));
    assert_eq!(
        got,
        vec![
            Err(Error::Rejected(speed(Channel::One, 10))),
            Ok(Response::Accepted(speed(Channel::Two, 20))),
        ]
    );
    let e = got[0].unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert_eq!(e.to_string(), "motor controller rejected `!S 1 10`");
}

#[test]
fn garbled_lines_are_typed_errors() {
    let q = Command::Query(Query::Speeds);
    let cases: [(&[u8], ReplyError); 5] = [
        (b"xx+\r", ReplyError::Unrecognised),
        (b"\x00\xff\x13S=1:2\r", ReplyError::BadKey),
        (b"S=120:\r", ReplyError::MissingValue),
        (b"S=12a:4\r", ReplyError::BadNumber),
        (
            b"S=1111111111111111111111111111111111111111:2\r",
            ReplyError::Overlong,
        ),
    ];
    for (reply, err) in cases {
        let (r, d) = ask(Config::default(), Query::Speeds, reply);
        assert_eq!(r, Err(Error::Reply(q, err)), "{reply:?}");
        assert!(d.is_idle());
    }
    let e: Error<SerialKind> = Error::Reply(q, ReplyError::MissingValue);
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert_eq!(
        e.to_string(),
        "motor controller's reply to `?S`: reply is missing a value"
    );
}

#[test]
fn stray_bytes_with_nothing_outstanding_are_dropped() {
    let mut port = ScriptedSerial::new();
    // Noise and an old reply sitting in the port before the driver sends anything.
    port.bytes(b"\x00\xffjunk\r+\rS=9:9\r")
        .after_write(b"?S\r")
        .bytes(b"\r\nS=1:2\r\n");
    let mut d = driver(port, Config::default());
    d.query(Query::Speeds, T0).unwrap();
    assert_eq!(one(&mut d, at(1)), Ok(Response::Speeds(wheels(1.0, 2.0))));
    // The trailing `\n` arrives with nothing outstanding: polling an idle driver drops it.
    assert_eq!(d.poll(at(2)), Err(nb::Error::WouldBlock));
    assert!(d.serial().is_drained());
}

#[test]
fn reply_in_chunks() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"?S\r")
        .bytes(b"S=1")
        .would_block(1)
        .bytes(b"20:-3")
        .would_block(1)
        .bytes(b"\r");
    let mut d = driver(port, Config::default());
    d.query(Query::Speeds, T0).unwrap();
    assert_eq!(d.poll(at(1)), Err(nb::Error::WouldBlock));
    assert_eq!(d.poll(at(2)), Err(nb::Error::WouldBlock));
    assert_eq!(d.poll(at(3)), Ok(Response::Speeds(wheels(120.0, -3.0))));
}

#[test]
fn cut_off_reply_is_truncated_at_the_deadline() {
    let q = Command::Query(Query::Speeds);
    let mut port = ScriptedSerial::new();
    port.after_write(b"?S\r").bytes(b"S=12");
    let mut d = driver(port, Config::default());
    d.query(Query::Speeds, T0).unwrap();
    assert_eq!(d.poll(at(10)), Err(nb::Error::WouldBlock));
    assert_eq!(d.poll(at(49)), Err(nb::Error::WouldBlock));
    let e = one(&mut d, at(50)).unwrap_err();
    assert_eq!(e, Error::Truncated(q));
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert_eq!(d.outstanding(), 1, "resynchronising");
    assert_eq!(d.serial().written(), b"?S\r~RWD\r");
}

#[test]
fn missing_reply_times_out_and_a_late_one_is_dropped() {
    let mut config = Config::default();
    config.reply_timeout_ms = 20;
    let mut port = ScriptedSerial::new();
    // The answer to ?FF comes only after three empty reads: too late.
    port.after_write(b"?FF\r")
        .would_block(3)
        .bytes(b"FF=0\r")
        .after_write(b"~RWD\r")
        .bytes(b"RWD=500\r")
        .after_write(b"?S\r")
        .bytes(b"S=4:5\r");
    let mut d = driver(port, config);
    d.query(Query::Faults, T0).unwrap();
    assert_eq!(d.poll(at(5)), Err(nb::Error::WouldBlock));
    assert_eq!(d.poll(at(19)), Err(nb::Error::WouldBlock));
    let Err(nb::Error::Other(e)) = d.poll(at(20)) else {
        panic!("no timeout")
    };
    assert_eq!(e, Error::Timeout(Command::Query(Query::Faults)));
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert_eq!(
        e.to_string(),
        "motor controller did not answer `?FF` in time"
    );
    // The driver resynchronises: `~RWD`, and ?S queued behind it. The late `FF=0` arrives
    // before `RWD=500`, so it is dropped, not taken as the answer to ?S.
    d.query(Query::Speeds, at(30)).unwrap();
    assert_eq!(d.serial().written(), b"?FF\r~RWD\r?S\r");
    assert_eq!(
        drain(&mut d, at(31)),
        vec![
            Ok(Response::Watchdog(500)),
            Ok(Response::Speeds(wheels(4.0, 5.0)))
        ]
    );
    assert_eq!(d.telemetry().faults, None);
    assert!(d.is_idle());
}

#[test]
fn a_resynchronisation_drops_every_line_before_its_answer() {
    let mut port = ScriptedSerial::new();
    // `-` to a query is out of step; the replies to the two `!S` that follow, and noise, come
    // before the answer to `~RWD`.
    port.after_write(b"?FF\r")
        .bytes(b"+\r")
        .after_write(b"~RWD\r")
        .bytes(b"+\r+\r\x7f#junk\rFF=0\r")
        .would_block(1)
        .bytes(b"RWD=500\r+\r");
    let mut d = driver(port, Config::default());
    d.query(Query::Faults, T0).unwrap();
    assert_eq!(
        drain(&mut d, at(1)),
        vec![Err(Error::Unexpected(Command::Query(Query::Faults)))]
    );
    // Queued while resynchronising: it goes out behind `~RWD`, and its `+` is matched.
    d.send(Command::Stop(Channel::One), at(2)).unwrap();
    assert_eq!(d.serial().written(), b"?FF\r~RWD\r!MS 1\r");
    assert_eq!(
        drain(&mut d, at(3)),
        vec![
            Ok(Response::Watchdog(500)),
            Ok(Response::Accepted(Command::Stop(Channel::One)))
        ]
    );
    assert!(d.is_idle());
}

// --- serial port errors, back-pressure, capacity ---------------------------------------------

#[test]
fn serial_errors_are_typed() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"?S\r")
        .bytes(b"S=")
        .read_error(SerialKind::Noise);
    let mut d = driver(port, Config::default());
    d.query(Query::Speeds, T0).unwrap();
    let e = one(&mut d, at(1)).unwrap_err();
    assert_eq!(e, Error::Serial(SerialKind::Noise));
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert!(d.is_idle());

    let mut port = ScriptedSerial::new();
    port.fail_write_at(3, SerialKind::Other);
    let mut d = driver(port, Config::default());
    let e = d.set_wheels(wheels(1.0, 2.0), T0).unwrap_err();
    assert_eq!(e, Error::Serial(SerialKind::Other));
    assert_eq!(e.kind(), ErrorKind::Other);
    assert_eq!(d.serial().written(), b"!S ");
    assert!(d.is_idle());
}

#[test]
fn a_full_transmitter_is_resumed_by_poll() {
    let mut port = ScriptedSerial::new();
    port.block_write_at(4, 2)
        .after_write(b"!S 2 2\r")
        .bytes(b"+\r+\r");
    let mut d = driver(port, Config::default());
    d.set_wheels(wheels(1.0, 2.0), T0).unwrap();
    assert_eq!(d.serial().written(), b"!S 1");
    assert_eq!(d.poll(at(1)), Err(nb::Error::WouldBlock));
    assert_eq!(d.serial().written(), b"!S 1");
    assert_eq!(
        drain(&mut d, at(2)),
        accepted(&[speed(Channel::One, 1), speed(Channel::Two, 2)])
    );
    assert_eq!(d.serial().written(), b"!S 1 1\r!S 2 2\r");
    assert!(d.serial().flushes() >= 1);
}

#[test]
fn busy_when_replies_pile_up_but_stop_always_goes_out() {
    let mut d = driver(ScriptedSerial::new(), Config::default());
    for _ in 0..4 {
        d.set_wheels(wheels(1.0, 1.0), T0).unwrap();
    }
    assert_eq!(d.outstanding(), 8);
    let before = d.serial().written().len();
    assert_eq!(d.set_wheels(wheels(1.0, 1.0), T0), Err(Error::Busy));
    assert_eq!(d.query(Query::Faults, T0), Err(Error::Busy));
    assert_eq!(d.serial().written().len(), before);
    // The stop gives up on the outstanding replies, which are still coming: it goes out
    // behind a resynchronisation.
    d.stop_all(T0).unwrap();
    assert!(
        d.serial()
            .written()
            .ends_with(b"!S 2 1\r~RWD\r!MS 1\r!MS 2\r")
    );
    assert_eq!(d.outstanding(), 3);
}

// --- as the guide's Drive --------------------------------------------------------------------

#[test]
fn drive_collects_the_previous_cycles_replies() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r")
        .bytes(b"+\r+\r")
        .after_write(b"!S 2 -20\r")
        .bytes(b"-\r+\r");
    let mut d = driver(port, Config::default());
    d.at(T0).set_wheels(wheels(10.0, 20.0)).unwrap();
    d.at(at(33)).set_wheels(wheels(10.0, -20.0)).unwrap();
    // The rejection of the second cycle's first command surfaces in the third cycle.
    let e = d.at(at(66)).set_wheels(wheels(0.0, 0.0)).unwrap_err();
    assert_eq!(e, Error::Rejected(speed(Channel::One, 10)));
    assert_eq!(
        d.serial().written(),
        b"!S 1 10\r!S 2 20\r!S 1 10\r!S 2 -20\r"
    );
    // The guide then stops: `!MS` for both channels.
    d.at(at(66)).stop().unwrap();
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
        if let Err(e) = d.at(at(33 * k)).set_wheels(wheels(5.0, 5.0)) {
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
    assert_eq!(d.at(at(198)).stop(), Ok(()));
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
    d.at(T0).set_wheels(wheels(10.0, 20.0)).unwrap();
    d.at(at(33)).set_wheels(wheels(10.0, 21.0)).unwrap();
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
    d.at(at(66)).set_wheels(wheels(10.0, 22.0)).unwrap();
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
    d.at(T0).set_wheels(wheels(10.0, 20.0)).unwrap();
    d.at(at(33)).set_wheels(wheels(10.0, 21.0)).unwrap();
    assert_eq!(d.bad_replies(), 2);
    let e = d.at(at(66)).set_wheels(wheels(10.0, 22.0)).unwrap_err();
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
        let r = d.at(at(60 * k)).set_wheels(wheels(1.0, k as f32));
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
    let e = d.at(at(1)).set_wheels(wheels(5.0, 5.0)).unwrap_err();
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
        let report = guide.step(now, &mut camera, &mut d.at(now), &mut estop);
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

// --- never a panic or a hang -----------------------------------------------------------------

proptest! {
    #[test]
    fn parse_line_never_panics(line in proptest::collection::vec(any::<u8>(), 0..48)) {
        let _ = parse_line(&line);
    }

    /// Whatever bytes answer whatever command, in whatever chunks: the driver returns a
    /// response or a typed error, and by the deadline it has settled and is idle.
    #[test]
    fn any_reply_bytes_settle_by_the_deadline(
        reply in proptest::collection::vec(
            prop_oneof![
                any::<u8>(),
                proptest::sample::select(b"+-=:\r\n!?SAFTVXMRP0123456789".to_vec()),
            ],
            0..64,
        ),
        pauses in proptest::collection::vec(0..4usize, 0..8),
        echo in any::<bool>(),
        which in 0..8usize,
    ) {
        let command = [
            Command::Query(Query::Speeds),
            Command::Query(Query::MotorAmps),
            Command::Query(Query::Volts),
            Command::Query(Query::Temperatures),
            Command::Query(Query::Faults),
            Command::Query(Query::MaxRpm),
            Command::EmergencyStop,
            speed(Channel::Two, -7),
        ][which];
        let text = command.encode();
        let mut port = ScriptedSerial::new();
        port.after_write(text.as_bytes());
        if echo {
            port.bytes(text.as_bytes());
        }
        // Split the reply into chunks separated by pauses.
        let mut rest = &reply[..];
        for &p in &pauses {
            let (head, tail) = rest.split_at(rest.len().min(p * 3 + 1));
            port.bytes(head).would_block(p);
            rest = tail;
        }
        port.bytes(rest);
        let mut d = driver(port, Config::default());
        d.send(command, T0).unwrap();
        let mut outcomes = Vec::new();
        for t in 0..=50 {
            match d.poll(at(t)) {
                Ok(r) => outcomes.push(Ok(r)),
                Err(nb::Error::Other(e)) => outcomes.push(Err(e)),
                Err(nb::Error::WouldBlock) => {}
            }
        }
        // Settled: idle, or resynchronising (only `~RWD` outstanding, perhaps timed out too).
        prop_assert!(d.outstanding() <= 1);
        if !d.is_idle() {
            prop_assert!(d.serial().written().ends_with(b"~RWD\r"));
        }
        // A resynchronisation's own `~RWD` may time out (or be cut off) by then too.
        let sync = Command::Query(Query::Watchdog);
        outcomes.retain(|o| {
            !matches!(o, Err(Error::Timeout(c) | Error::Truncated(c)) if *c == sync)
        });
        prop_assert_eq!(outcomes.len(), 1, "{:?}", outcomes);
        if let Ok(r) = outcomes[0] {
            // Success needs the bytes of a complete line.
            prop_assert!(reply.contains(&b'\r'), "{:?}", r);
        }
    }
}
