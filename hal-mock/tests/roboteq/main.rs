//! The Roboteq driver against a scripted serial port: the exact bytes it sends, and what it
//! makes of every kind of reply — accepted, rejected, echoed, garbled, cut off, late, absent.
//!
//! One test binary; the helpers are here, the tests in one module per concern.

mod commands;
mod drive;
mod queries;
mod replies;
mod robustness;

use embedded_hal_nb::serial::ErrorKind as SerialKind;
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
    d.queue_wheels(speeds, T0).unwrap();
    d.serial().written().to_vec()
}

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
