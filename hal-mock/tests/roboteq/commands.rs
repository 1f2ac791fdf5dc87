//! What the driver sends: the start-up sequence, and wheel commands in each form (`!S`, `!G`,
//! `!M`) with channel mapping, inversion, rounding and clamping; stops.

use super::*;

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
    d.queue_wheels(wheels(7.0, -5.0), T0).unwrap();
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
    d.queue_wheels(WheelSpeeds::ZERO, T0).unwrap();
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
        d.queue_wheels(wheels(f32::NAN, 0.0), T0),
        Err(Error::InvalidSpeed)
    );
    assert_eq!(
        d.queue_wheels(wheels(1.0, f32::NAN), T0),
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
