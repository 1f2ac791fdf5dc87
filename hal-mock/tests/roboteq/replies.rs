//! Replies that go wrong — rejected, garbled, stray, chunked, cut off, late, absent — and
//! resynchronisation; serial port errors, back-pressure and capacity.

use super::*;

#[test]
fn rejection_is_typed_and_keeps_later_replies_in_order() {
    let mut port = ScriptedSerial::new();
    port.after_write(b"!S 2 20\r").bytes(b"-\r+\r");
    let mut d = driver(port, Config::default());
    d.queue_wheels(wheels(10.0, 20.0), T0).unwrap();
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
    let e = d.queue_wheels(wheels(1.0, 2.0), T0).unwrap_err();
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
    d.queue_wheels(wheels(1.0, 2.0), T0).unwrap();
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
        d.queue_wheels(wheels(1.0, 1.0), T0).unwrap();
    }
    assert_eq!(d.outstanding(), 8);
    let before = d.serial().written().len();
    assert_eq!(d.queue_wheels(wheels(1.0, 1.0), T0), Err(Error::Busy));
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
