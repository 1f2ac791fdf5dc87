//! A Roboteq controller emulator speaking the ASCII protocol of `docs/roboteq.md`.
//!
//! [`Emulator`] is pure: [`Emulator::feed`] takes the bytes the driver sent and returns the
//! bytes the controller would answer; [`Emulator::tick`] moves its clock (time is passed in,
//! as everywhere else). [`spawn`] runs one on a byte stream — typically a pseudo-terminal
//! master — in a thread, so the real driver can talk to it through a real serial port.
//!
//! What it models:
//!
//! - echo on until `^ECHOF 1` (every received byte is sent back as it arrives; `^ECHOF 0`
//!   turns it back on);
//! - `+` for an accepted command, `-` for a malformed, unknown or out-of-range one (counted in
//!   [`Emulator::garbage_lines`]); empty lines are ignored;
//! - per-channel commanded speeds from `!S ch rpm`, `!G ch v` (v / 1000 · max RPM),
//!   `!M a b`, `!MS ch`; `!EX` forces both to 0 (commands are still accepted, and remembered)
//!   until `!MG`;
//! - `^RWD ms`: when no `!` command arrived for `ms`, both speeds drop to 0;
//! - queries `?S`, `?A`, `?V`, `?T`, `?FF` (with or without a channel), `~MXRPM` and `~RWD`;
//!   the encoders report the commanded speed exactly.
//!
//! A noisy line, for tests of the driver's resynchronisation: [`Emulator::garble_next`] and
//! [`Emulator::garble_every`] spoil whole reply lines (a noise byte and `#` before the
//! answer, so no parser takes it), counted in [`Emulator::garbled_replies`];
//! [`Emulator::inject_noise`] puts given bytes before the next answer;
//! [`Emulator::delay_next_reply`] makes a reply (and all after it) late.
//! [`Emulator::commands_received`] counts the lines received by command, to check what the
//! driver asked and how often.
//!
//! It never panics on input: an overlong line is dropped whole and counted as garbage.

use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use trajguide_core::hal::Instant;

/// Longest command line accepted; longer lines are garbage.
pub const MAX_LINE: usize = 64;

/// Fault flag bit for an emergency stop (`docs/roboteq.md`: 16 e-stop).
pub const FAULT_ESTOP: u16 = 16;

/// The emulated controller.
#[derive(Clone, Debug)]
pub struct Emulator {
    echo: bool,
    /// Commanded RPM per channel (index 0 is channel 1).
    commanded: [i32; 2],
    max_rpm: [u16; 2],
    amps_x10: [i32; 2],
    volts: [i32; 3],
    temperatures: Vec<i32>,
    faults: u16,
    emergency_stop: bool,
    watchdog_ms: u32,
    watchdog_trips: usize,
    last_command: Instant,
    now: Instant,
    line: Vec<u8>,
    overlong: bool,
    garbage: usize,
    accepted: usize,
    noise: Vec<u8>,
    garble_next: usize,
    garble_every: usize,
    replies: usize,
    garbled: usize,
    received: Vec<(String, usize)>,
    delay_next_ms: Option<u64>,
    /// Replies held back until this time, from `hold_from` in the current feed's output.
    held_until: Option<Instant>,
    hold_from: Option<usize>,
    held: Vec<u8>,
    history: Vec<[i32; 2]>,
}

/// What a garbled reply line starts with (then the answer itself).
pub const GARBLE: &[u8] = b"\x7f#";

/// Most entries [`Emulator::history`] keeps (the oldest are dropped beyond).
pub const HISTORY: usize = 100_000;

impl Default for Emulator {
    fn default() -> Emulator {
        Emulator::new()
    }
}

impl Emulator {
    /// A controller as after power-up: echo on, motors stopped, no watchdog, max RPM
    /// 3000:3000, 13.5 V internal, 24.0 V battery, 5000 mV, 31/28/29 °C, no faults.
    pub fn new() -> Emulator {
        Emulator {
            echo: true,
            commanded: [0; 2],
            max_rpm: [3000; 2],
            amps_x10: [0; 2],
            volts: [135, 240, 5000],
            temperatures: vec![31, 28, 29],
            faults: 0,
            emergency_stop: false,
            watchdog_ms: 0,
            watchdog_trips: 0,
            last_command: Instant(0),
            now: Instant(0),
            line: Vec::with_capacity(MAX_LINE),
            overlong: false,
            garbage: 0,
            accepted: 0,
            noise: Vec::new(),
            garble_next: 0,
            garble_every: 0,
            replies: 0,
            garbled: 0,
            received: Vec::new(),
            delay_next_ms: None,
            held_until: None,
            hold_from: None,
            held: Vec::new(),
            history: Vec::new(),
        }
    }

    /// Takes bytes from the driver and returns the controller's answer bytes.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for &b in bytes {
            if self.echo {
                out.push(b);
            }
            if b == b'\r' {
                let line = std::mem::take(&mut self.line);
                if self.overlong {
                    self.overlong = false;
                    self.garbage += 1;
                    self.answer(&mut out, b"-");
                } else if !line.is_empty() {
                    self.execute(&line, &mut out);
                }
            } else if b == b'\n' {
                // Terminals send `\r\n`; the `\n` alone means nothing.
            } else if self.overlong {
                // The rest of an overlong line is dropped with it.
            } else if self.line.len() < MAX_LINE {
                self.line.push(b);
            } else {
                self.overlong = true;
                self.line.clear();
            }
        }
        match self.held_until {
            Some(until) if self.now < until => {
                let from = self.hold_from.take().unwrap_or(0).min(out.len());
                self.held.extend(out.drain(from..));
            }
            // Due: what was held goes first, in order.
            Some(_) => {
                let mut due = self.release_due();
                due.append(&mut out);
                out = due;
            }
            None => {}
        }
        out
    }

    /// The next reply line, and every byte after it, comes `ms` milliseconds late (by the
    /// clock [`Emulator::tick`] moves), as from a busy controller: [`Emulator::feed`] holds
    /// them back, and [`Emulator::release_due`] gives them once their time has come (the
    /// [`spawn_realtime`] thread sends them).
    pub fn delay_next_reply(&mut self, ms: u64) {
        self.delay_next_ms = Some(ms);
    }

    /// Reply bytes held back by [`Emulator::delay_next_reply`] whose time has come.
    pub fn release_due(&mut self) -> Vec<u8> {
        match self.held_until {
            Some(until) if self.now >= until => {
                self.held_until = None;
                std::mem::take(&mut self.held)
            }
            _ => Vec::new(),
        }
    }

    /// Moves the clock to `now`; the watchdog may stop the motors.
    pub fn tick(&mut self, now: Instant) {
        self.now = Instant(now.0.max(self.now.0));
        if self.watchdog_ms > 0
            && self.commanded != [0, 0]
            && self.now.0.saturating_sub(self.last_command.0) >= u64::from(self.watchdog_ms) * 1000
        {
            self.commanded = [0, 0];
            self.watchdog_trips += 1;
        }
    }

    /// Bytes put before the next answer (noise on the line, for tests of garbled replies).
    pub fn inject_noise(&mut self, bytes: &[u8]) {
        self.noise.extend_from_slice(bytes);
    }

    /// The next `n` reply lines arrive garbled ([`GARBLE`] before each).
    pub fn garble_next(&mut self, n: usize) {
        self.garble_next = n;
    }

    /// From now on every `n`th reply line (counted since power-up) arrives garbled; 0 stops.
    pub fn garble_every(&mut self, n: usize) {
        self.garble_every = n;
    }

    /// Reply lines sent garbled so far.
    pub fn garbled_replies(&self) -> usize {
        self.garbled
    }

    /// Lines received whose command (the text before the first space, any case) is `head`,
    /// e.g. `"?FF"`, `"^RWD"`, `"!S"`; malformed lines are counted by their first word too.
    pub fn commands_received(&self, head: &str) -> usize {
        let head = head.to_ascii_uppercase();
        self.received
            .iter()
            .find(|(h, _)| *h == head)
            .map_or(0, |&(_, n)| n)
    }

    /// The clock, as last moved by [`Emulator::tick`].
    pub fn now(&self) -> Instant {
        self.now
    }

    /// The effective speeds, RPM, of channels 1 and 2 (0 during an emergency stop).
    pub fn speeds(&self) -> [i32; 2] {
        if self.emergency_stop {
            [0, 0]
        } else {
            self.commanded
        }
    }

    /// Whether received bytes are echoed.
    pub fn echo(&self) -> bool {
        self.echo
    }

    /// Whether `!EX` is in force.
    pub fn emergency_stopped(&self) -> bool {
        self.emergency_stop
    }

    /// The armed watchdog, ms (0: off).
    pub fn watchdog_ms(&self) -> u32 {
        self.watchdog_ms
    }

    /// How often the watchdog stopped the motors.
    pub fn watchdog_trips(&self) -> usize {
        self.watchdog_trips
    }

    /// Lines answered `-` (malformed, unknown, out of range, overlong).
    pub fn garbage_lines(&self) -> usize {
        self.garbage
    }

    /// Lines answered `+` or with values.
    pub fn accepted_lines(&self) -> usize {
        self.accepted
    }

    /// Sets the `?FF` fault flags.
    pub fn set_faults(&mut self, flags: u16) {
        self.faults = flags;
    }

    /// Sets the `~MXRPM` values of channels 1 and 2.
    pub fn set_max_rpm(&mut self, max: [u16; 2]) {
        self.max_rpm = max;
    }

    /// Sets the `?A` values (amps x10) of channels 1 and 2.
    pub fn set_motor_amps(&mut self, amps_x10: [i32; 2]) {
        self.amps_x10 = amps_x10;
    }

    /// The commanded speeds of both channels (as [`Emulator::speeds`] would answer) after
    /// every accepted wheel command (`!S`, `!G`, `!M`, `!MS`), oldest first; at most
    /// [`HISTORY`] entries. What a test reads to see how the wheels were driven during a run
    /// that ends stopped.
    pub fn history(&self) -> &[[i32; 2]] {
        &self.history
    }

    /// Sets the `?V` values: internal volts x10, battery volts x10, 5 V output mV.
    pub fn set_volts(&mut self, volts: [i32; 3]) {
        self.volts = volts;
    }

    /// Sets the `?T` values, °C.
    pub fn set_temperatures(&mut self, temperatures: &[i32]) {
        self.temperatures = temperatures.to_vec();
    }

    fn answer(&mut self, out: &mut Vec<u8>, text: &[u8]) {
        if let Some(ms) = self.delay_next_ms.take() {
            self.held_until = Some(Instant(self.now.0 + ms * 1000));
            self.hold_from = Some(out.len());
        }
        out.append(&mut self.noise);
        self.replies += 1;
        let periodic = self.garble_every > 0 && self.replies.is_multiple_of(self.garble_every);
        if self.garble_next > 0 || periodic {
            self.garble_next = self.garble_next.saturating_sub(1);
            self.garbled += 1;
            out.extend_from_slice(GARBLE);
        }
        out.extend_from_slice(text);
        out.push(b'\r');
    }

    fn count_received(&mut self, line: &[u8]) {
        let text = String::from_utf8_lossy(line);
        let head = text
            .trim()
            .split(' ')
            .next()
            .unwrap_or("")
            .to_ascii_uppercase();
        match self.received.iter_mut().find(|(h, _)| *h == head) {
            Some((_, n)) => *n += 1,
            None => self.received.push((head, 1)),
        }
    }

    fn execute(&mut self, line: &[u8], out: &mut Vec<u8>) {
        self.count_received(line);
        let reply = std::str::from_utf8(line)
            .ok()
            .and_then(|text| self.interpret(text.trim()));
        match reply {
            Some(text) => {
                self.accepted += 1;
                self.answer(out, text.as_bytes());
            }
            None => {
                self.garbage += 1;
                self.answer(out, b"-");
            }
        }
    }

    /// The answer to one line, or `None` for `-`.
    fn interpret(&mut self, text: &str) -> Option<String> {
        let (head, rest) = text.split_at(text.find(' ').unwrap_or(text.len()));
        let args: Vec<i64> = rest
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        let upper = head.to_ascii_uppercase();
        let (sigil, name) = upper.split_at_checked(1)?;
        match sigil {
            "!" => {
                self.runtime(name, &args)?;
                self.last_command = self.now;
                Some("+".into())
            }
            "^" => {
                self.set_config(name, &args)?;
                Some("+".into())
            }
            "?" | "~" => self.query(sigil, name, &args),
            _ => None,
        }
    }

    fn runtime(&mut self, name: &str, args: &[i64]) -> Option<()> {
        let channel = |c: i64| match c {
            1 => Some(0usize),
            2 => Some(1usize),
            _ => None,
        };
        let go = |v: i64, max: u16| {
            (-1000..=1000)
                .contains(&v)
                .then(|| (v * i64::from(max) / 1000) as i32)
        };
        match (name, args) {
            ("S", &[c, rpm]) => {
                let c = channel(c)?;
                let rpm = i32::try_from(rpm).ok().filter(|r| r.abs() <= 65535)?;
                self.commanded[c] = rpm;
            }
            ("G", &[c, v]) => {
                let c = channel(c)?;
                self.commanded[c] = go(v, self.max_rpm[c])?;
            }
            ("M", &[a, b]) => {
                self.commanded = [go(a, self.max_rpm[0])?, go(b, self.max_rpm[1])?];
            }
            ("MS", &[c]) => self.commanded[channel(c)?] = 0,
            ("EX", &[]) => {
                self.emergency_stop = true;
                self.faults |= FAULT_ESTOP;
            }
            ("MG", &[]) => {
                self.emergency_stop = false;
                self.faults &= !FAULT_ESTOP;
            }
            _ => return None,
        }
        if matches!(name, "S" | "G" | "M" | "MS") {
            if self.history.len() == HISTORY {
                self.history.remove(0);
            }
            self.history.push(self.speeds());
        }
        Some(())
    }

    fn set_config(&mut self, name: &str, args: &[i64]) -> Option<()> {
        match (name, args) {
            ("ECHOF", &[v @ (0 | 1)]) => self.echo = v == 0,
            ("RWD", &[ms]) => {
                self.watchdog_ms = u32::try_from(ms).ok().filter(|&ms| ms <= 65000)?;
                self.last_command = self.now;
            }
            _ => return None,
        }
        Some(())
    }

    fn query(&self, sigil: &str, name: &str, args: &[i64]) -> Option<String> {
        let values: Vec<i64> = match (sigil, name) {
            ("?", "S") => self.speeds().iter().map(|&v| v.into()).collect(),
            ("?", "A") => self.amps_x10.iter().map(|&v| v.into()).collect(),
            ("?", "V") => self.volts.iter().map(|&v| v.into()).collect(),
            ("?", "T") => self.temperatures.iter().map(|&v| v.into()).collect(),
            ("?", "FF") => vec![self.faults.into()],
            ("~", "MXRPM") => self.max_rpm.iter().map(|&v| v.into()).collect(),
            ("~", "RWD") => vec![self.watchdog_ms.into()],
            _ => return None,
        };
        let values = match args {
            [] => values,
            &[c] => {
                let i = usize::try_from(c).ok()?.checked_sub(1)?;
                vec![*values.get(i)?]
            }
            _ => return None,
        };
        let joined: Vec<String> = values.iter().map(i64::to_string).collect();
        Some(format!("{name}={}", joined.join(":")))
    }
}

/// An [`Emulator`] running in a thread on a byte stream; see [`spawn`].
pub struct EmulatorThread<T> {
    emulator: Arc<Mutex<Emulator>>,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<io::Result<T>>>,
}

impl<T> Drop for EmulatorThread<T> {
    /// Asks the thread to stop (and close the stream) without waiting for it.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl<T> EmulatorThread<T> {
    /// Runs `f` on the emulator (to set faults, advance its clock, read its speeds).
    pub fn with<R>(&self, f: impl FnOnce(&mut Emulator) -> R) -> R {
        let mut emulator = self.emulator.lock().unwrap_or_else(PoisonError::into_inner);
        f(&mut emulator)
    }

    /// Stops the thread and gives back the stream (drop it to close, e.g., a pty master), or
    /// the I/O error that ended the thread.
    pub fn stop(mut self) -> io::Result<T> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(io::Error::other("emulator thread panicked")),
            None => Err(io::Error::other("emulator thread already stopped")),
        }
    }
}

/// Runs `emulator` on `stream` in a thread until [`EmulatorThread::stop`]; its clock moves
/// only by [`Emulator::tick`] (through [`EmulatorThread::with`]), for tests that script time.
///
/// The stream must be non-blocking (`WouldBlock` when no byte is there), so the thread can see
/// the stop request: it sleeps 1 ms whenever there is nothing to read. `EIO` on read is taken
/// as "no peer yet" (a pty master reads `EIO` while its slave is closed) and retried. Any other
/// read or write error ends the thread and is returned by [`EmulatorThread::stop`].
pub fn spawn<T>(emulator: Emulator, stream: T) -> EmulatorThread<T>
where
    T: Read + Write + Send + 'static,
{
    start(emulator, stream, false)
}

/// As [`spawn`], but the thread also ticks the emulator's clock in real time (microseconds
/// since the spawn), so its serial watchdog trips on its own, as a real controller's does.
pub fn spawn_realtime<T>(emulator: Emulator, stream: T) -> EmulatorThread<T>
where
    T: Read + Write + Send + 'static,
{
    start(emulator, stream, true)
}

/// An emulator in real time ([`spawn_realtime`]) on a new pseudo-terminal: the thread and
/// the path of the terminal's slave, which the code under test opens as its serial port.
#[cfg(unix)]
pub fn on_pty(
    emulator: Emulator,
) -> io::Result<(EmulatorThread<std::fs::File>, std::path::PathBuf)> {
    let (master, path) = crate::pty::open()?;
    Ok((spawn_realtime(emulator, master), path))
}

fn start<T>(emulator: Emulator, stream: T, realtime: bool) -> EmulatorThread<T>
where
    T: Read + Write + Send + 'static,
{
    let emulator = Arc::new(Mutex::new(emulator));
    let stop = Arc::new(AtomicBool::new(false));
    let handle = {
        let (emulator, stop) = (Arc::clone(&emulator), Arc::clone(&stop));
        thread::spawn(move || run(&emulator, &stop, stream, realtime))
    };
    EmulatorThread {
        emulator,
        stop,
        handle: Some(handle),
    }
}

/// `EIO` (5 on Linux), what a pty master reads while no slave is open.
const EIO: i32 = 5;

fn run<T: Read + Write>(
    emulator: &Mutex<Emulator>,
    stop: &AtomicBool,
    mut stream: T,
    realtime: bool,
) -> io::Result<T> {
    let mut buf = [0u8; 256];
    let origin = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if realtime {
            let now = Instant(u64::try_from(origin.elapsed().as_micros()).unwrap_or(u64::MAX));
            let due = {
                let mut e = emulator.lock().unwrap_or_else(PoisonError::into_inner);
                e.tick(now);
                e.release_due()
            };
            write_all(&mut stream, &due, stop)?;
        }
        let n = match stream.read(&mut buf) {
            Ok(0) => 0,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock || e.raw_os_error() == Some(EIO) => 0,
            Err(e) => return Err(e),
        };
        if n == 0 {
            thread::sleep(Duration::from_millis(1));
            continue;
        }
        let reply = emulator
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .feed(&buf[..n]);
        write_all(&mut stream, &reply, stop)?;
    }
    Ok(stream)
}

/// `write_all` on a non-blocking stream: waits out `WouldBlock`, gives up when stopped.
fn write_all<T: Write>(stream: &mut T, mut bytes: &[u8], stop: &AtomicBool) -> io::Result<()> {
    while !bytes.is_empty() && !stop.load(Ordering::Relaxed) {
        match stream.write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                thread::sleep(Duration::from_millis(1));
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echo_until_echof_then_plain_replies() {
        let mut e = Emulator::new();
        assert_eq!(e.feed(b"^ECHOF 1\r"), b"^ECHOF 1\r+\r");
        assert!(!e.echo());
        assert_eq!(e.feed(b"!S 1 120\r"), b"+\r");
        assert_eq!(e.feed(b"?S\r"), b"S=120:0\r");
        assert_eq!(e.feed(b"?S 1\r"), b"S=120\r");
    }

    #[test]
    fn go_multi_stop_and_estop() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r");
        e.set_max_rpm([2000, 1000]);
        assert_eq!(e.feed(b"!G 1 500\r!G 2 -250\r"), b"+\r+\r");
        assert_eq!(e.speeds(), [1000, -250]);
        assert_eq!(e.feed(b"!M -1000 1000\r"), b"+\r");
        assert_eq!(e.speeds(), [-2000, 1000]);
        assert_eq!(e.feed(b"!MS 2\r"), b"+\r");
        assert_eq!(e.speeds(), [-2000, 0]);
        assert_eq!(e.feed(b"!EX\r!S 2 100\r?FF\r"), b"+\r+\rFF=16\r");
        assert_eq!(e.speeds(), [0, 0]);
        assert_eq!(e.feed(b"!MG\r?FF\r"), b"+\rFF=0\r");
        assert_eq!(e.speeds(), [-2000, 100]);
    }

    #[test]
    fn rejects_and_counts_garbage() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r");
        let out = e.feed(b"!G 1 1001\r!S 3 1\rhello\r\xff\xfe\r!S 1\r?Q\r\r");
        assert_eq!(out, b"-\r-\r-\r-\r-\r-\r");
        assert_eq!(e.garbage_lines(), 6);
        assert_eq!(e.speeds(), [0, 0]);
        let long = [b'x'; 200];
        assert_eq!(e.feed(&long), b"");
        assert_eq!(e.feed(b"\r?FF\r"), b"-\rFF=0\r");
        assert_eq!(e.garbage_lines(), 7);
    }

    #[test]
    fn watchdog_stops_motors_when_commands_stop() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r^RWD 200\r!S 1 100\r!S 2 -100\r");
        e.tick(Instant::from_millis(150));
        assert_eq!(e.speeds(), [100, -100]);
        // A query does not feed the watchdog; a `!` command does.
        e.feed(b"?S\r");
        e.tick(Instant::from_millis(199));
        e.feed(b"!S 1 100\r");
        e.tick(Instant::from_millis(398));
        assert_eq!(e.speeds(), [100, -100]);
        e.tick(Instant::from_millis(399));
        assert_eq!(e.speeds(), [0, 0]);
        assert_eq!(e.watchdog_trips(), 1);
    }

    #[test]
    fn queries_report_settable_values() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r");
        e.set_motor_amps([52, -48]);
        e.set_faults(1 | 8);
        assert_eq!(e.feed(b"?A\r?V\r?T\r?FF\r~MXRPM\r"), {
            let s: &[u8] = b"A=52:-48\rV=135:240:5000\rT=31:28:29\rFF=9\rMXRPM=3000:3000\r";
            s
        });
        e.inject_noise(b"#~");
        assert_eq!(e.feed(b"?FF\r"), b"#~FF=9\r");
        e.feed(b"^RWD 300\r");
        assert_eq!(e.feed(b"~RWD\r"), b"RWD=300\r");
    }

    #[test]
    fn delays_a_reply_and_everything_after_it() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r");
        e.tick(Instant::from_millis(10));
        e.delay_next_reply(80);
        assert_eq!(e.feed(b"!S 1 5\r"), b"");
        e.tick(Instant::from_millis(50));
        assert_eq!(e.feed(b"?FF\r"), b"");
        assert_eq!(e.release_due(), b"");
        e.tick(Instant::from_millis(90));
        assert_eq!(e.release_due(), b"+\rFF=0\r");
        assert_eq!(e.feed(b"?FF\r"), b"FF=0\r");
    }

    #[test]
    fn garbles_replies_on_request_and_counts_commands() {
        let mut e = Emulator::new();
        e.feed(b"^ECHOF 1\r");
        e.garble_next(2);
        assert_eq!(e.feed(b"!S 1 5\r?FF\r?ff\r"), b"\x7f#+\r\x7f#FF=0\rFF=0\r");
        assert_eq!(e.garbled_replies(), 2);
        // Replies so far: 4 (with ^ECHOF's); every 3rd from now: the 6th.
        e.garble_every(3);
        assert_eq!(e.feed(b"?FF\r?FF\r?FF\r"), b"FF=0\r\x7f#FF=0\rFF=0\r");
        assert_eq!(e.garbled_replies(), 3);
        assert_eq!(e.commands_received("?FF"), 5);
        assert_eq!(e.commands_received("!s"), 1);
        assert_eq!(e.commands_received("^ECHOF"), 1);
        assert_eq!(e.commands_received("!G"), 0);
    }
}
