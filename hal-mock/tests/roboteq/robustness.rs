//! Never a panic or a hang, whatever bytes arrive.

use proptest::prelude::*;

use super::*;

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
