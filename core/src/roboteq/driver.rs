//! The driver: a transmit queue, the replies outstanding, the line being received, and the
//! bad-reply count; [`Roboteq`] as the guide's [`Drive`].

use embedded_hal_nb::serial::{self, Read, Write};
use heapless::Deque;

use super::command::{Channel, Command, GO_LIMIT, MAX_COMMAND_LEN, Query};
use super::config::{Config, Side, WheelCommand};
use super::error::{BadReply, Error};
use super::reply::{LineBuffer, Reply, parse_line};
use super::status::{self, Response, Telemetry};
use super::{MAX_BAD_REPLIES, MAX_PENDING, MAX_READ_PER_POLL};
use crate::hal::{Drive, Instant, WheelSpeeds};

/// The command whose answer ends a resynchronisation.
const SYNC: Command = Command::Query(Query::Watchdog);

const TX_CAPACITY: usize = MAX_PENDING * MAX_COMMAND_LEN;
/// A command awaiting its reply.
#[derive(Clone, Copy, Debug)]
struct Pending {
    command: Command,
    deadline: Instant,
    /// The `~RWD` of a resynchronisation: lines before its answer are dropped.
    sync: bool,
}

/// A Roboteq controller on serial port `S`.
pub struct Roboteq<S> {
    serial: S,
    config: Config,
    tx: Deque<u8, TX_CAPACITY>,
    pending: Deque<Pending, MAX_PENDING>,
    rx: LineBuffer,
    telemetry: Telemetry,
    /// When the recent bad replies came (within the window), oldest first.
    recent_bad: Deque<Instant, MAX_BAD_REPLIES>,
    bad_total: usize,
    last_bad: Option<BadReply>,
}

impl<S, E> Roboteq<S>
where
    S: Read<u8, Error = E> + Write<u8, Error = E>,
    E: serial::Error,
{
    /// A driver on `serial`; nothing is sent until a command is queued.
    pub fn new(serial: S, config: Config) -> Roboteq<S> {
        Roboteq {
            serial,
            config,
            tx: Deque::new(),
            pending: Deque::new(),
            rx: LineBuffer::new(),
            telemetry: Telemetry::default(),
            recent_bad: Deque::new(),
            bad_total: 0,
            last_bad: None,
        }
    }

    /// How many bad replies [`Roboteq::service`] has counted since the start (the one that
    /// made an [`Error::Unreliable`], if any, included).
    pub fn bad_replies(&self) -> usize {
        self.bad_total
    }

    /// The latest bad reply [`Roboteq::service`] counted.
    pub fn last_bad_reply(&self) -> Option<BadReply> {
        self.last_bad
    }

    /// The settings (with [`Config::max_rpm`] as read by `~MXRPM`, if it was).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The latest answer to each query.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// The serial port.
    pub fn serial(&self) -> &S {
        &self.serial
    }

    /// The serial port, mutably.
    pub fn serial_mut(&mut self) -> &mut S {
        &mut self.serial
    }

    /// Gives the serial port back.
    pub fn free(self) -> S {
        self.serial
    }

    /// How many replies are outstanding.
    pub fn outstanding(&self) -> usize {
        self.pending.len()
    }

    /// Whether every queued command has been answered (or given up on).
    pub fn is_idle(&self) -> bool {
        self.pending.is_empty()
    }

    /// Queues the start-up sequence: `^ECHOF 1`, `^RWD <watchdog_ms>`, and `~MXRPM` if
    /// [`Config::read_max_rpm`]. Poll until idle: its answer updates [`Config::max_rpm`].
    /// Whatever was outstanding is forgotten and waiting input dropped first: the controller
    /// (or the port) starts afresh.
    pub fn setup(&mut self, now: Instant) -> Result<(), Error<E>> {
        self.forget();
        self.discard_input();
        let watchdog = Command::Watchdog {
            ms: self.config.watchdog_ms,
        };
        let commands = [Command::EchoOff, watchdog, Command::Query(Query::MaxRpm)];
        let n = if self.config.read_max_rpm { 3 } else { 2 };
        self.enqueue(&commands[..n], now, false)
    }

    /// Queues both wheels' speeds, RPM, in the configured form (channel 1 first); see the
    /// module docs for clamping. Only queues: [`Drive::set_wheels`] services earlier replies
    /// first.
    pub fn queue_wheels(&mut self, speeds: WheelSpeeds, now: Instant) -> Result<(), Error<E>> {
        if speeds.left_rpm.is_nan() || speeds.right_rpm.is_nan() {
            return Err(Error::InvalidSpeed);
        }
        let value = |channel: Channel| {
            let side = if self.config.channel(Side::Left) == channel {
                Side::Left
            } else {
                Side::Right
            };
            let rpm = match side {
                Side::Left => speeds.left_rpm,
                Side::Right => speeds.right_rpm,
            };
            self.config.wire_value(side, rpm)
        };
        let (v1, v2) = (value(Channel::One), value(Channel::Two));
        // wire_value keeps `!G` values within ±1000 and `!S` within ±u16::MAX.
        let go = |v: i32| v.clamp(-i32::from(GO_LIMIT), i32::from(GO_LIMIT)) as i16;
        let commands = match self.config.command {
            WheelCommand::Speed => [
                Command::Speed {
                    channel: Channel::One,
                    rpm: v1,
                },
                Command::Speed {
                    channel: Channel::Two,
                    rpm: v2,
                },
            ],
            WheelCommand::Go => [
                Command::Go {
                    channel: Channel::One,
                    value: go(v1),
                },
                Command::Go {
                    channel: Channel::Two,
                    value: go(v2),
                },
            ],
            WheelCommand::Multi => {
                let multi = Command::Multi {
                    ch1: go(v1),
                    ch2: go(v2),
                };
                return self.enqueue(&[multi], now, false);
            }
        };
        self.enqueue(&commands, now, false)
    }

    /// Queues `!MS 1` and `!MS 2`. Never [`Error::Busy`]: if no room is left, the replies
    /// still outstanding are given up on to make room.
    pub fn stop_all(&mut self, now: Instant) -> Result<(), Error<E>> {
        self.enqueue(
            &[Command::Stop(Channel::One), Command::Stop(Channel::Two)],
            now,
            true,
        )
    }

    /// Queues `!EX`: the motors stay off until [`Roboteq::release_emergency_stop`]. Never
    /// [`Error::Busy`], as for [`Roboteq::stop_all`].
    pub fn emergency_stop(&mut self, now: Instant) -> Result<(), Error<E>> {
        self.enqueue(&[Command::EmergencyStop], now, true)
    }

    /// Queues `!MG`, releasing an emergency stop.
    pub fn release_emergency_stop(&mut self, now: Instant) -> Result<(), Error<E>> {
        self.enqueue(&[Command::Release], now, false)
    }

    /// Queues a query; its answer comes from [`Roboteq::poll`] and lands in
    /// [`Roboteq::telemetry`].
    pub fn query(&mut self, query: Query, now: Instant) -> Result<(), Error<E>> {
        self.enqueue(&[Command::Query(query)], now, false)
    }

    /// Queues any command, e.g. a single `!MS 2` or `!G 1 500`.
    pub fn send(&mut self, command: Command, now: Instant) -> Result<(), Error<E>> {
        self.enqueue(&[command], now, false)
    }

    /// Writes what is queued, reads what has arrived, and returns the oldest exchange once
    /// complete. `WouldBlock`: not yet (or nothing is outstanding).
    pub fn poll(&mut self, now: Instant) -> nb::Result<Response, Error<E>> {
        self.transmit().map_err(nb::Error::Other)?;
        if self.pending.is_empty() {
            self.discard_input();
            return Err(nb::Error::WouldBlock);
        }
        for _ in 0..MAX_READ_PER_POLL {
            match self.serial.read() {
                Ok(byte) => {
                    if let Some(done) = self.on_byte(byte, now) {
                        return done.map_err(nb::Error::Other);
                    }
                }
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(e)) => {
                    self.forget();
                    return Err(nb::Error::Other(Error::Serial(e)));
                }
            }
        }
        match self.pending.front() {
            Some(p) if now >= p.deadline => {
                let command = p.command;
                let error = if self.rx.is_empty() {
                    Error::Timeout(command)
                } else {
                    Error::Truncated(command)
                };
                self.resync(now).map_err(nb::Error::Other)?;
                Err(nb::Error::Other(error))
            }
            _ => Err(nb::Error::WouldBlock),
        }
    }

    /// Completes every exchange that can complete now. Bad replies are counted (module docs):
    /// the error is the first other one, [`Error::Unreliable`] once there are too many bad
    /// replies, or [`Error::Fault`] if a `?FF` answer reported any fault.
    pub fn service(&mut self, now: Instant) -> Result<(), Error<E>> {
        // Each `Ok` or bad reply retires at least one outstanding exchange and a
        // resynchronisation queues at most one, whose deadline is later than `now`; so this
        // ends.
        loop {
            match self.poll(now) {
                Ok(Response::Faults(flags)) if !flags.is_empty() => {
                    return Err(Error::Fault(flags));
                }
                Ok(_) => {}
                Err(nb::Error::WouldBlock) => return Ok(()),
                Err(nb::Error::Other(e)) => match e.bad_reply() {
                    Some(bad) => self.count_bad_reply(bad, now)?,
                    None => return Err(e),
                },
            }
        }
    }

    /// Notes a bad reply at `now`; [`Error::Unreliable`] when it makes
    /// [`Config::bad_replies`] within the window.
    fn count_bad_reply(&mut self, bad: BadReply, now: Instant) -> Result<(), Error<E>> {
        let window_us = u64::from(self.config.bad_reply_window_ms) * 1000;
        while let Some(&t) = self.recent_bad.front() {
            if now.0.saturating_sub(t.0) < window_us {
                break;
            }
            self.recent_bad.pop_front();
        }
        if self.recent_bad.is_full() {
            self.recent_bad.pop_front();
        }
        // Room was made above.
        let _ = self.recent_bad.push_back(now);
        self.bad_total += 1;
        self.last_bad = Some(bad);
        let limit = usize::from(self.config.bad_replies).clamp(1, MAX_BAD_REPLIES);
        if self.recent_bad.len() >= limit {
            self.recent_bad.clear();
            return Err(Error::Unreliable {
                count: limit as u8,
                window_ms: self.config.bad_reply_window_ms,
                last: bad,
            });
        }
        Ok(())
    }

    fn enqueue(
        &mut self,
        commands: &[Command],
        now: Instant,
        urgent: bool,
    ) -> Result<(), Error<E>> {
        if self.pending.is_empty() {
            self.discard_input();
        }
        let encoded = commands.iter().map(Command::encode);
        let bytes: usize = encoded.clone().map(|e| e.as_bytes().len()).sum();
        let room = |me: &Self| {
            me.pending.capacity() - me.pending.len() >= commands.len()
                && me.tx.capacity() - me.tx.len() >= bytes
        };
        if !room(self) {
            if !urgent {
                return Err(Error::Busy);
            }
            // The forgotten replies are still coming: resynchronise (one `~RWD` ahead of
            // `commands`, which leaves room for the two commands of a stop).
            self.forget();
            self.push(SYNC, now, true);
        }
        for command in commands {
            // Room was checked above.
            self.push(*command, now, false);
        }
        self.transmit()
    }

    /// Queues one command. The caller checks for room; without it nothing is queued.
    fn push(&mut self, command: Command, now: Instant, sync: bool) {
        let deadline = Instant(
            now.0
                .saturating_add(u64::from(self.config.reply_timeout_ms) * 1000),
        );
        let encoded = command.encode();
        let bytes = encoded.as_bytes();
        if self.pending.is_full() || self.tx.capacity() - self.tx.len() < bytes.len() {
            return;
        }
        let _ = self.pending.push_back(Pending {
            command,
            deadline,
            sync,
        });
        for &b in bytes {
            let _ = self.tx.push_back(b);
        }
    }

    /// Writes queued bytes until the port would block.
    fn transmit(&mut self) -> Result<(), Error<E>> {
        let mut wrote = false;
        while let Some(&byte) = self.tx.front() {
            match self.serial.write(byte) {
                Ok(()) => {
                    self.tx.pop_front();
                    wrote = true;
                }
                Err(nb::Error::WouldBlock) => return Ok(()),
                Err(nb::Error::Other(e)) => {
                    self.forget();
                    return Err(Error::Serial(e));
                }
            }
        }
        if wrote {
            // Only asks the port to push its buffer out; `WouldBlock` is "still draining".
            if let Err(nb::Error::Other(e)) = self.serial.flush() {
                self.forget();
                return Err(Error::Serial(e));
            }
        }
        Ok(())
    }

    /// Drops bytes that belong to no outstanding command (late replies, noise).
    fn discard_input(&mut self) {
        self.rx.clear();
        for _ in 0..MAX_READ_PER_POLL {
            // A read error here only loses bytes that were being dropped anyway.
            if let Err(nb::Error::WouldBlock) = self.serial.read() {
                break;
            }
        }
    }

    /// Handles one received byte; `Some` when it completed the oldest exchange.
    fn on_byte(&mut self, byte: u8, now: Instant) -> Option<Result<Response, Error<E>>> {
        if !self.rx.push(byte) {
            return None;
        }
        let front = *self.pending.front()?;
        let command = front.command;
        let parsed = match self.rx.line() {
            Ok(line) if line == command.encode().text() => {
                self.rx.clear();
                return None;
            }
            Ok(line) => parse_line(line),
            Err(e) => Err(e),
        };
        self.rx.clear();
        if front.sync
            && !matches!(&parsed, Ok(Reply::Values(v)) if v.key() == Query::Watchdog.key())
        {
            // A reply to a forgotten command: dropped until the `RWD=` answer.
            return None;
        }
        self.pending.pop_front();
        let result = match parsed {
            Ok(Reply::Accepted) if !command.is_query() => Ok(Response::Accepted(command)),
            Ok(Reply::Rejected) => Err(Error::Rejected(command)),
            Ok(Reply::Values(values)) => match command {
                Command::Query(q) => {
                    status::decode(q, &values, &self.config).ok_or(Error::Unexpected(command))
                }
                _ => Err(Error::Unexpected(command)),
            },
            Ok(Reply::Accepted | Reply::Echo) => Err(Error::Unexpected(command)),
            Err(e) => Err(Error::Reply(command, e)),
        };
        match &result {
            Ok(response) => {
                self.telemetry.record(response);
                if let Response::MaxRpm(max) = response {
                    self.config.max_rpm = *max;
                }
            }
            // A rejection and a garbled line are whole lines in their place: the exchanges
            // behind them are still in step. A misplaced answer is not.
            Err(Error::Rejected(_) | Error::Reply(..)) => {}
            Err(_) => {
                if let Err(e) = self.resync(now) {
                    return Some(Err(e));
                }
            }
        }
        Some(result)
    }

    /// Forgets everything in flight and resynchronises: queues `~RWD` and drops every line
    /// until its answer (module docs).
    fn resync(&mut self, now: Instant) -> Result<(), Error<E>> {
        self.forget();
        self.push(SYNC, now, true);
        self.transmit()
    }

    /// Forgets everything in flight.
    fn forget(&mut self) {
        self.tx.clear();
        self.pending.clear();
        self.rx.clear();
    }
}

/// The driver as the guide's drive: each call first [services](Roboteq::service) the replies
/// of earlier commands at `now`, then queues its own — `set_wheels` as
/// [`Roboteq::queue_wheels`], `stop` as [`Roboteq::stop_all`] (`!MS 1`, `!MS 2`), which is
/// queued even when servicing failed.
impl<S, E> Drive for Roboteq<S>
where
    S: Read<u8, Error = E> + Write<u8, Error = E>,
    E: serial::Error,
{
    type Error = Error<E>;

    fn set_wheels(&mut self, speeds: WheelSpeeds, now: Instant) -> Result<(), Error<E>> {
        self.service(now)?;
        self.queue_wheels(speeds, now)
    }

    fn stop(&mut self, now: Instant) -> Result<(), Error<E>> {
        let serviced = self.service(now);
        self.stop_all(now)?;
        serviced
    }
}
