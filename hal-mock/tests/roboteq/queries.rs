//! Queries and their typed answers, and answers that do not fit the query.

use super::*;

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
