//! The motor side of `drive` and `record`: the core Roboteq driver over a serial port, or
//! over an emulated controller in memory for `--motor none` and `--dry-run`.
//!
//! `--motor none` and `--dry-run` both talk to the `hal-mock` [`Emulator`] in memory: the
//! driver runs exactly as on the robot (setup, echo, replies, queries), and what it wrote can
//! be printed byte for byte. `--dry-run` never opens the port it is given. Anything else is
//! a serial port path, opened with [`SerialDevice`] (reopened with backoff when it goes
//! away; [`Motor::setup`] sets the controller up again after that).
//!
//! Status: [`Motor::poll_status`] keeps asking `?FF` (10 times a second), `?S` (5 times) and
//! `?V`, `?A`, `?T` (once each) while the driver has room, at most two queries at a time
//! (`docs/roboteq.md` has the byte budget); the answers land in [`Motor::telemetry`], and a
//! fault flag in `?FF` makes the next wheel command fail, which stops the guide. Bad replies
//! the driver survived are told once each by [`Motor::take_notices`].
//!
//! The [`Motor`] is the guide's [`Drive`]: the loop tells it the time once a cycle
//! ([`Motor::tick`]) and passes the same `now` to the step, and a wheel command that reaches
//! it more than the controller's watchdog period of wall-clock time after the loop's clock
//! read its `now` (the process was frozen mid-step) is stale: a stop goes out instead.

use std::collections::VecDeque;
use std::fmt::Write as _;

use anyhow::{Result, anyhow};
use trajguide_core::hal::{Drive, Instant, WheelSpeeds};
use trajguide_core::roboteq::{self, Query, Roboteq, Telemetry};
use trajguide_hal_linux::serial::{SerialConfig, SerialDevice, SerialError};
use trajguide_hal_mock::emulator::Emulator;

use super::settings::MotorSettings;

/// Seconds between two status ticks: each asks `?FF`, and one more query in turn.
const STATUS_TICK_S: f32 = 0.1;
/// What a tick asks besides `?FF`, by the tick's number modulo 10: `?S` on even ticks (5 Hz),
/// `?V`, `?A`, `?T` once a second each.
const TICK_QUERIES: [Option<Query>; 10] = [
    Some(Query::Speeds),
    Some(Query::Volts),
    Some(Query::Speeds),
    Some(Query::MotorAmps),
    Some(Query::Speeds),
    Some(Query::Temperatures),
    Some(Query::Speeds),
    None,
    Some(Query::Speeds),
    None,
];
/// Queries are only queued while at most this many replies are outstanding, so wheel
/// commands always find room.
const QUERY_ROOM: usize = 2;

/// The port under the driver.
pub enum Link {
    /// The emulated controller in memory.
    Emulated(EmulatedPort),
    /// A real serial port.
    Serial(SerialDevice),
}

/// The port of `--motor none` / `--dry-run`: keeps what the driver writes and answers as the
/// [`Emulator`] does.
pub struct EmulatedPort {
    emulator: Emulator,
    /// Whether to keep what is written (for `--dry-run`'s printout).
    keep: bool,
    written: Vec<u8>,
    replies: VecDeque<u8>,
}

impl embedded_hal_nb::serial::ErrorType for Link {
    type Error = SerialError;
}

impl embedded_hal_nb::serial::Read<u8> for Link {
    fn read(&mut self) -> nb::Result<u8, SerialError> {
        match self {
            Link::Emulated(p) => p.replies.pop_front().ok_or(nb::Error::WouldBlock),
            Link::Serial(s) => s.read(),
        }
    }
}

impl embedded_hal_nb::serial::Write<u8> for Link {
    fn write(&mut self, byte: u8) -> nb::Result<(), SerialError> {
        match self {
            Link::Emulated(p) => {
                if p.keep {
                    p.written.push(byte);
                }
                let answer = p.emulator.feed(&[byte]);
                p.replies.extend(answer);
                Ok(())
            }
            Link::Serial(s) => s.write(byte),
        }
    }

    fn flush(&mut self) -> nb::Result<(), SerialError> {
        match self {
            Link::Emulated(_) => Ok(()),
            Link::Serial(s) => s.flush(),
        }
    }
}

/// The motor controller of a run.
pub struct Motor {
    driver: Roboteq<Link>,
    /// The last driver error, in words (the guide keeps only its kind).
    last_error: Option<String>,
    next_query: Option<Instant>,
    queries: u32,
    /// [`Motor::reconnects`] when the controller was last set up.
    set_up_at: Option<usize>,
    /// The driver's bad replies already told in [`Motor::take_notices`].
    bad_told: usize,
    notices: Vec<String>,
    /// The latest [`Motor::tick`]: its `now`, and the wall clock then.
    ticked: Option<(Instant, std::time::Instant)>,
}

/// How many times [`Motor::stop_and_settle`] tries to stop the motors before it fails.
pub const STOP_ATTEMPTS: usize = 3;

impl Motor {
    /// `none` or a serial port path; with `dry_run` the port is never opened.
    pub fn open(spec: &str, dry_run: bool, settings: &MotorSettings) -> Result<Motor> {
        let link = if spec == "none" || dry_run {
            Link::Emulated(EmulatedPort {
                emulator: Emulator::new(),
                keep: dry_run,
                written: Vec::new(),
                replies: VecDeque::new(),
            })
        } else {
            let mut serial = SerialConfig::default();
            serial.baud_rate = settings.baud;
            Link::Serial(SerialDevice::open(spec, serial).map_err(|e| anyhow!("--motor: {e}"))?)
        };
        Ok(Motor {
            driver: Roboteq::new(link, settings.roboteq),
            last_error: None,
            next_query: None,
            queries: 0,
            set_up_at: None,
            bad_told: 0,
            notices: Vec::new(),
            ticked: None,
        })
    }

    /// Whether this is a real serial port.
    pub fn is_serial(&self) -> bool {
        matches!(self.driver.serial(), Link::Serial(_))
    }

    /// Whether the port is open (always for the emulated controller).
    pub fn connected(&self) -> bool {
        match self.driver.serial() {
            Link::Emulated(_) => true,
            Link::Serial(s) => s.is_connected(),
        }
    }

    /// The port, for messages: its path, or "emulated controller".
    pub fn name(&self) -> String {
        match self.driver.serial() {
            Link::Emulated(_) => "emulated controller".into(),
            Link::Serial(s) => s.path().display().to_string(),
        }
    }

    /// How often the serial port was reopened.
    pub fn reconnects(&self) -> usize {
        match self.driver.serial() {
            Link::Emulated(_) => 0,
            Link::Serial(s) => s.reconnects(),
        }
    }

    /// The last error in words: the driver's, or the port's when the port is closed.
    pub fn last_error(&self) -> Option<String> {
        if let Link::Serial(s) = self.driver.serial()
            && !s.is_connected()
            && let Some(e) = s.last_error()
        {
            return Some(format!("motor controller serial port: {e}"));
        }
        self.last_error.clone()
    }

    /// The latest answers to the status queries.
    pub fn telemetry(&self) -> &Telemetry {
        self.driver.telemetry()
    }

    /// The loop's time for this cycle, told just before the step: moves the emulated
    /// controller's clock (its watchdog), and is what a wheel command's `now` is checked
    /// against for staleness (module docs).
    pub fn tick(&mut self, now: Instant) {
        self.ticked = Some((now, std::time::Instant::now()));
        if let Link::Emulated(p) = self.driver.serial_mut() {
            p.emulator.tick(now);
        }
    }

    /// Whether the port was reopened since the controller was last set up (the port reopens
    /// by itself when a read or write finds it due): the controller may have lost power too,
    /// so echo and the watchdog must be set again before it is driven.
    pub fn needs_setup(&self) -> bool {
        self.set_up_at != Some(self.reconnects())
    }

    /// The bytes written since the last call (with `--dry-run`; empty otherwise).
    pub fn take_written(&mut self) -> Vec<u8> {
        match self.driver.serial_mut() {
            Link::Emulated(p) => std::mem::take(&mut p.written),
            Link::Serial(_) => Vec::new(),
        }
    }

    /// Sets the controller up (`^ECHOF 1`, `^RWD`, optionally `~MXRPM`) and waits for every
    /// answer; the error in words.
    pub fn setup(&mut self, clock: &dyn Fn() -> Instant) -> Result<(), String> {
        self.driver.setup(clock()).map_err(|e| self.note(&e))?;
        self.settle(clock)?;
        // Counted after the answers: a closed port reopens when setup first writes to it, and
        // every answer came through the port opened then.
        self.set_up_at = Some(self.reconnects());
        // The wait for the answers is not a frozen loop: the latest tick's time stays valid
        // for the command that follows in the same cycle.
        if let Some((now, _)) = self.ticked {
            self.ticked = Some((now, std::time::Instant::now()));
        }
        Ok(())
    }

    /// The controller's serial watchdog, seconds (`^RWD`, armed at setup).
    pub fn watchdog_s(&self) -> f32 {
        f32::from(self.driver.config().watchdog_ms) / 1000.0
    }

    /// Bad replies the driver survived since the start (garbled, late, out of step).
    pub fn bad_replies(&self) -> usize {
        self.driver.bad_replies()
    }

    /// Lines to print since the last call: each bad reply survived, in words.
    pub fn take_notices(&mut self) -> Vec<String> {
        let total = self.driver.bad_replies();
        if total > self.bad_told
            && let Some(last) = self.driver.last_bad_reply()
        {
            let c = self.driver.config();
            let more = total - self.bad_told;
            let what = if more == 1 {
                String::new()
            } else {
                format!(" ({more} since the last notice)")
            };
            self.notices.push(format!(
                "{last}{what}: counted, driving on ({total} bad replies so far; {} within {} ms \
                 stop the run)",
                c.bad_replies, c.bad_reply_window_ms
            ));
        }
        self.bad_told = total;
        std::mem::take(&mut self.notices)
    }

    /// Stops both motors (`!MS 1`, `!MS 2`) and waits for the answers. A failure (a late
    /// reply to an earlier command, a garbled answer) is retried from a clean queue, up to
    /// [`STOP_ATTEMPTS`] attempts in all; the error lists each distinct failure. (With one
    /// retry, a reply made late by a loaded machine followed by one garbled answer failed the
    /// stop of a run whose line was 1 garbled reply in 50.)
    pub fn stop_and_settle(&mut self, clock: &dyn Fn() -> Instant) -> Result<(), String> {
        let mut failures: Vec<String> = Vec::new();
        for _ in 0..STOP_ATTEMPTS {
            let attempt = self
                .driver
                .stop_all(clock())
                .map_err(|e| self.note(&e))
                .and_then(|()| self.settle(clock));
            match attempt {
                Ok(()) => return Ok(()),
                Err(e) if !failures.contains(&e) => failures.push(e),
                Err(_) => {}
            }
        }
        Err(failures.join("; again: "))
    }

    /// Whether a wheel command for `now` comes too late to send: later, by the wall clock, than
    /// the controller's watchdog period after the loop's clock read `now` (as of the latest
    /// [`Motor::tick`]; never without one).
    fn stale(&self, now: Instant) -> bool {
        let Some((ticked, wall)) = self.ticked else {
            return false;
        };
        let since_tick = i128::try_from(wall.elapsed().as_micros()).unwrap_or(i128::MAX);
        let late_us = since_tick - (i128::from(now.0) - i128::from(ticked.0));
        late_us > i128::from(self.driver.config().watchdog_ms) * 1000
    }

    fn wrap(&mut self, r: Result<(), roboteq::Error<SerialError>>) -> Result<(), MotorError> {
        r.map_err(|e| {
            let kind = trajguide_core::hal::Error::kind(&e);
            MotorError(self.note(&e), kind)
        })
    }

    /// Queues the status queries that are due, if the driver has room.
    pub fn poll_status(&mut self, now: Instant) {
        if self.next_query.is_some_and(|t| now < t) || self.driver.outstanding() > QUERY_ROOM {
            return;
        }
        self.next_query = Some(Instant(now.0 + (STATUS_TICK_S * 1e6) as u64));
        let other = TICK_QUERIES[self.queries as usize % TICK_QUERIES.len()];
        self.queries = self.queries.wrapping_add(1);
        for q in std::iter::once(Query::Faults).chain(other) {
            // Busy or a port error: the next wheel command reports it.
            let _ = self.driver.query(q, now);
        }
    }

    /// Polls until nothing is outstanding; the first error in words.
    fn settle(&mut self, clock: &dyn Fn() -> Instant) -> Result<(), String> {
        // Every exchange has its own deadline, so this ends.
        while !self.driver.is_idle() {
            match self.driver.poll(clock()) {
                Ok(_) => {}
                Err(nb::Error::WouldBlock) => {
                    std::thread::sleep(std::time::Duration::from_millis(1))
                }
                Err(nb::Error::Other(e)) => return Err(self.note(&e)),
            }
        }
        Ok(())
    }

    fn note(&mut self, e: &roboteq::Error<SerialError>) -> String {
        let text = describe(e);
        self.last_error = Some(text.clone());
        text
    }
}

/// A driver error in words (the port's error by its `Display`, not its `Debug`).
pub fn describe(e: &roboteq::Error<SerialError>) -> String {
    match e {
        roboteq::Error::Serial(s) => format!("motor controller serial port: {s}"),
        e => e.to_string(),
    }
}

/// The telemetry as a status-line fragment: measured RPM, battery volts, motor amps,
/// temperatures, faults.
pub fn status_text(t: &Telemetry) -> String {
    let mut s = String::new();
    if let Some(rpm) = t.speeds {
        let _ = write!(s, "  enc L {:5.0} R {:5.0}", rpm.left_rpm, rpm.right_rpm);
    }
    if let Some(v) = t.volts {
        let _ = write!(s, "  {:.1} V", v.battery);
    }
    if let Some(a) = t.motor_amps {
        let _ = write!(s, "  L {:.1} R {:.1} A", a.left, a.right);
    }
    if let Some(temps) = t.temperatures {
        let list: Vec<String> = temps.celsius().iter().map(i32::to_string).collect();
        let _ = write!(s, "  {} °C", list.join("/"));
    }
    match t.faults {
        Some(f) if !f.is_empty() => {
            let _ = write!(s, "  faults: {f}");
        }
        Some(_) => s.push_str("  no faults"),
        None => {}
    }
    s
}

/// The telemetry as fields of a drive log line: `enc_left`, `enc_right` (RPM), `battery_v`,
/// `amps_left`, `amps_right` (A), `temperatures_c` (the controller's order), `faults` (in
/// words); `null` until first answered.
pub fn log_fields(t: &Telemetry) -> serde_json::Map<String, serde_json::Value> {
    use serde_json::json;
    [
        ("enc_left", json!(t.speeds.map(|s| s.left_rpm))),
        ("enc_right", json!(t.speeds.map(|s| s.right_rpm))),
        ("battery_v", json!(t.volts.map(|v| v.battery))),
        ("amps_left", json!(t.motor_amps.map(|a| a.left))),
        ("amps_right", json!(t.motor_amps.map(|a| a.right))),
        (
            "temperatures_c",
            json!(t.temperatures.map(|c| c.celsius().to_vec())),
        ),
        ("faults", json!(t.faults.map(|f| f.to_string()))),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

/// A driver error in words.
#[derive(Debug)]
pub struct MotorError(pub String, trajguide_core::hal::ErrorKind);

impl std::fmt::Display for MotorError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl trajguide_core::hal::Error for MotorError {
    fn kind(&self) -> trajguide_core::hal::ErrorKind {
        self.1
    }
}

/// Each call first services the replies of earlier commands (the driver's own [`Drive`]),
/// noting errors in words; a stale wheel command (module docs) is sent as a stop.
impl Drive for Motor {
    type Error = MotorError;

    fn set_wheels(&mut self, speeds: WheelSpeeds, now: Instant) -> Result<(), MotorError> {
        if self.stale(now) {
            // Computed before a freeze (SIGSTOP, a stalled machine) that outlasted the
            // controller's watchdog: the motors stand, and the guide's next step, seeing the
            // gap, ramps up from zero. Sending this speed now would jump to it.
            return Drive::stop(self, now);
        }
        let r = self.driver.set_wheels(speeds, now);
        self.wrap(r)
    }

    fn stop(&mut self, now: Instant) -> Result<(), MotorError> {
        let r = self.driver.stop(now);
        self.wrap(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_polling_asks_faults_at_10_hz_and_amps_and_temperatures_once_a_second() {
        // Dry run: the emulated controller answers, and every byte sent is kept.
        let mut motor = Motor::open("/dev/null", true, &MotorSettings::default()).unwrap();
        motor.setup(&|| Instant(0)).unwrap();
        motor.take_written();
        // One loop step every 50 ms for a second.
        for k in 0..20u64 {
            let now = Instant(k * 50_000);
            motor.set_wheels(WheelSpeeds::ZERO, now).unwrap();
            motor.poll_status(now);
        }
        let sent = String::from_utf8(motor.take_written()).unwrap();
        let count = |q: &str| sent.split('\r').filter(|&l| l == q).count();
        assert_eq!(count("?FF"), 10, "{sent}");
        assert_eq!(count("?S"), 5, "{sent}");
        for q in ["?V", "?A", "?T"] {
            assert_eq!(count(q), 1, "{q}: {sent}");
        }
        motor
            .set_wheels(WheelSpeeds::ZERO, Instant(1_000_000))
            .unwrap();
        let status = status_text(motor.telemetry());
        assert!(status.contains("L 0.0 R 0.0 A"), "{status}");
        assert!(status.contains("31/28/29 °C"), "{status}");
        assert!(status.contains("no faults"), "{status}");
        let log = log_fields(motor.telemetry());
        assert_eq!(log["temperatures_c"], serde_json::json!([31, 28, 29]));
        assert_eq!(log["amps_right"], serde_json::json!(0.0));
    }

    fn emulator(motor: &mut Motor) -> &mut Emulator {
        match motor.driver.serial_mut() {
            Link::Emulated(p) => &mut p.emulator,
            Link::Serial(_) => unreachable!("a dry run"),
        }
    }

    #[test]
    fn the_final_stop_is_tried_three_times_and_its_failures_are_named() {
        let mut motor = Motor::open("/dev/null", true, &MotorSettings::default()).unwrap();
        motor.setup(&|| Instant(0)).unwrap();
        // The first two attempts each get a garbled answer; the third gets through.
        emulator(&mut motor).garble_next(2);
        let before = emulator(&mut motor).commands_received("!MS");
        assert_eq!(motor.stop_and_settle(&|| Instant(1_000)), Ok(()));
        let sent = emulator(&mut motor).commands_received("!MS") - before;
        assert!((4..=6).contains(&sent), "{sent} stop commands");
        // Every answer garbled: three attempts, then one error telling each failure once.
        emulator(&mut motor).garble_every(1);
        let before = emulator(&mut motor).commands_received("!MS");
        let e = motor.stop_and_settle(&|| Instant(2_000)).unwrap_err();
        assert_eq!(
            emulator(&mut motor).commands_received("!MS") - before,
            2 * STOP_ATTEMPTS,
            "{e}"
        );
        assert!(e.contains("unrecognised reply"), "{e}");
        let parts: Vec<&str> = e.split("; again: ").collect();
        let distinct: std::collections::HashSet<&str> = parts.iter().copied().collect();
        assert_eq!(
            distinct.len(),
            parts.len(),
            "each failure is told once: {e}"
        );
    }

    #[test]
    fn a_wheel_command_later_than_the_watchdog_after_its_tick_goes_out_as_a_stop() {
        let mut motor = Motor::open("/dev/null", true, &MotorSettings::default()).unwrap();
        motor.setup(&|| Instant(0)).unwrap();
        let speeds = WheelSpeeds {
            left_rpm: 30.0,
            right_rpm: 40.0,
        };
        // Told the time, then commanded at once: sent.
        motor.tick(Instant(1_000_000));
        motor.take_written();
        motor.set_wheels(speeds, Instant(1_000_000)).unwrap();
        assert_eq!(motor.take_written(), b"!S 1 30\r!S 2 40\r");
        // The process froze for 600 ms (watchdog 500) between the tick and the command: the
        // motors were stopped by the controller, so a stop goes out instead of the speeds.
        let frozen = std::time::Instant::now() - std::time::Duration::from_millis(600);
        motor.ticked = Some((Instant(2_000_000), frozen));
        motor.set_wheels(speeds, Instant(2_000_000)).unwrap();
        assert_eq!(motor.take_written(), b"!MS 1\r!MS 2\r");
        // A command for a later `now` is judged from its own time: 550 ms after the tick's,
        // it is 50 ms late, and is sent.
        motor.set_wheels(speeds, Instant(2_550_000)).unwrap();
        assert_eq!(motor.take_written(), b"!S 1 30\r!S 2 40\r");
    }
}
