//! Roboteq motor controller over its ASCII serial protocol (`docs/roboteq.md`).
//!
//! [`Roboteq`] drives any `embedded_hal_nb::serial::{Read<u8>, Write<u8>}` — a microcontroller
//! UART or a Linux serial port — without allocating and without reading a clock.
//!
//! # Design: queued commands, polled replies, time passed in
//!
//! Every method is non-blocking and takes `now` ([`Instant`], the caller's clock):
//!
//! 1. Commands are **queued**: [`Roboteq::setup`], [`Roboteq::set_wheels`],
//!    [`Roboteq::stop_all`], [`Roboteq::query`], ... format into a fixed transmit buffer, write
//!    as many bytes as the serial port takes right away, and note which reply each command
//!    expects and its deadline, `now + Config::reply_timeout_ms`. Up to [`MAX_PENDING`]
//!    replies may be outstanding; the controller answers in order.
//! 2. [`Roboteq::poll`] **advances**: it writes what is left of the queue, reads the bytes that
//!    have arrived (`WouldBlock` from the port means "no byte yet"), and returns the oldest
//!    outstanding exchange once complete, as a typed [`Response`] — or an [`Error`].
//!    `nb::Error::WouldBlock` means "not yet": call again later with a later `now`.
//!    A reply still missing when `now` reaches its deadline is [`Error::Timeout`] (or
//!    [`Error::Truncated`] when part of a line had arrived).
//!
//! A blocking caller with a clock writes `nb::block!(driver.poll(clock.now()))`.
//!
//! [`Roboteq::at`] lends the driver, with the loop's `now`, as a [`Drive`] for
//! [`Guide::step`](crate::guide::Guide::step): each `set_wheels` / `stop` first collects the
//! replies to the previous cycle's commands — so a rejection, too many bad replies, or a
//! fault flag reported by the latest `?FF` surfaces one cycle later as the drive's error, and
//! the guide stops — then queues the new commands. The controller's own serial watchdog
//! (`^RWD`, armed by [`Roboteq::setup`]) stops the motors if the commands stop coming.
//!
//! # Replies
//!
//! Echo on or off both work: a line equal to the command awaiting its reply is that command's
//! echo and is skipped. `+` completes a command, `-` is [`Error::Rejected`]; a query's
//! `KEY=a:b` answer is checked against the query (key, number of values, range) and decoded.
//! Bytes that arrive while no reply is awaited are stray and dropped before the next command
//! is sent. A line that cannot be parsed (stray bytes before a reply on the same line, noise,
//! a cut-off value) is [`Error::Reply`].
//!
//! # Bad replies and resynchronisation
//!
//! A noisy line garbles a reply now and then, and a busy controller answers late; neither
//! should end a run. The controller answers every command line with one line, in order, so:
//!
//! - a garbled line ([`Error::Reply`]) still answers its command: that exchange fails, the
//!   ones behind it stay in step;
//! - a missing, cut-off or misplaced answer ([`Error::Timeout`], [`Error::Truncated`],
//!   [`Error::Unexpected`]) means the driver no longer knows which line answers which
//!   command. It forgets what is outstanding and **resynchronises**: it sends `~RWD`, which it
//!   never asks otherwise, drops every line until the `RWD=` answer, and matches replies to
//!   commands again from there. Commands queued meanwhile go out behind `~RWD`, so nothing
//!   waits. A resynchronisation that itself gets no answer is one more timeout, and starts
//!   another.
//!
//! [`Roboteq::poll`] returns each of these as it happens. [`Roboteq::service`] (and so the
//! guide's [`Drive`]) counts them instead ([`Roboteq::bad_replies`]): only
//! [`Config::bad_replies`] of them within [`Config::bad_reply_window_ms`] are an error,
//! [`Error::Unreliable`], naming the last. A rejection (`-`, a complete answer in step) and a
//! serial port error are errors at once.
//!
//! # Wheels
//!
//! [`Config`] says which channel is the left wheel, whether either side is inverted, and the
//! command form ([`WheelCommand`]): `!S` (RPM), `!G` or `!M` (-1000..=1000, a fraction of the
//! channel's maximum RPM). Speeds are clamped to ±[`Config::max_rpm`] of their side (so `!G` /
//! `!M` values stay within ±1000) and rounded to the nearest integer; a NaN speed is refused
//! with [`Error::InvalidSpeed`] and nothing is sent.

mod command;
mod reply;
mod status;

pub use command::{Channel, Command, Encoded, GO_LIMIT, MAX_COMMAND_LEN, Query, RPM_LIMIT};
pub use reply::{LineBuffer, MAX_KEY, MAX_LINE, MAX_VALUES, Reply, ReplyError, Values, parse_line};
pub use status::{FaultFlags, MaxRpm, MotorAmps, Response, Telemetry, Temperatures, Voltages};

use core::fmt;

use embedded_hal_nb::serial::{self, Read, Write};
use heapless::Deque;

use crate::hal::{self, Drive, ErrorKind, Instant, WheelSpeeds};

/// Most replies outstanding at once (four cycles of two per-channel commands).
pub const MAX_PENDING: usize = 8;

/// Most bytes one [`Roboteq::poll`] reads, so a babbling line cannot hold the caller.
pub const MAX_READ_PER_POLL: usize = 256;

/// Largest [`Config::bad_replies`]: the driver remembers this many bad replies' times.
pub const MAX_BAD_REPLIES: usize = 16;

/// The command whose answer ends a resynchronisation.
const SYNC: Command = Command::Query(Query::Watchdog);

const TX_CAPACITY: usize = MAX_PENDING * MAX_COMMAND_LEN;

/// A wheel side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Side {
    /// Left wheel.
    Left,
    /// Right wheel.
    Right,
}

/// How wheel speeds go on the wire.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WheelCommand {
    /// `!S 1 rpm\r!S 2 rpm\r`: closed-loop speed in RPM, one command per channel.
    #[default]
    Speed,
    /// `!G 1 v\r!G 2 v\r`: v = 1000 · rpm / max RPM, one command per channel.
    Go,
    /// `!M v1 v2\r`: both channels in one command, values as for [`WheelCommand::Go`].
    Multi,
}

/// Wiring and protocol settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct Config {
    /// The channel of the left wheel; the right wheel is on the other. Default channel 1.
    pub left_channel: Channel,
    /// Negate the left wheel's speed (motor mounted mirrored). Default `false`.
    pub invert_left: bool,
    /// Negate the right wheel's speed. Default `false`.
    pub invert_right: bool,
    /// Command form. Default [`WheelCommand::Speed`].
    pub command: WheelCommand,
    /// Maximum RPM per side: the clamp for every command and 1000 in `!G` / `!M`. Must match
    /// the controller's `MXRPM`; [`Config::read_max_rpm`] reads it. Default 3000 both.
    pub max_rpm: MaxRpm,
    /// Serial watchdog armed by [`Roboteq::setup`], ms (0 disables it). Default 500.
    pub watchdog_ms: u16,
    /// Whether [`Roboteq::setup`] also reads `~MXRPM` into [`Config::max_rpm`]. Default `false`.
    pub read_max_rpm: bool,
    /// How long a reply may take, ms. Default 50.
    pub reply_timeout_ms: u16,
    /// This many bad replies (garbled, cut off, late, misplaced) within
    /// [`Config::bad_reply_window_ms`] are [`Error::Unreliable`]; fewer are counted and
    /// survived. 1 makes the first one an error; at most [`MAX_BAD_REPLIES`] (larger counts
    /// as that). Default 3.
    pub bad_replies: u8,
    /// The window of [`Config::bad_replies`], ms. Default 1000.
    pub bad_reply_window_ms: u16,
}

impl Default for Config {
    fn default() -> Config {
        Config {
            left_channel: Channel::One,
            invert_left: false,
            invert_right: false,
            command: WheelCommand::Speed,
            max_rpm: MaxRpm {
                left: 3000,
                right: 3000,
            },
            watchdog_ms: 500,
            read_max_rpm: false,
            reply_timeout_ms: 50,
            bad_replies: 3,
            bad_reply_window_ms: 1000,
        }
    }
}

impl Config {
    /// The channel of `side`.
    pub const fn channel(&self, side: Side) -> Channel {
        match side {
            Side::Left => self.left_channel,
            Side::Right => self.left_channel.other(),
        }
    }

    fn inverted(&self, side: Side) -> bool {
        match side {
            Side::Left => self.invert_left,
            Side::Right => self.invert_right,
        }
    }

    fn side_max_rpm(&self, side: Side) -> u16 {
        match side {
            Side::Left => self.max_rpm.left,
            Side::Right => self.max_rpm.right,
        }
    }

    fn undo_inversion(&self, side: Side, rpm: i32) -> i32 {
        if self.inverted(side) {
            rpm.saturating_neg()
        } else {
            rpm
        }
    }

    /// The value sent for `side` at `rpm`: RPM for `!S`, else -1000..=1000.
    fn wire_value(&self, side: Side, rpm: f32) -> i32 {
        let rpm = if self.inverted(side) { -rpm } else { rpm };
        let max = f32::from(self.side_max_rpm(side));
        let rpm = rpm.clamp(-max, max);
        match self.command {
            WheelCommand::Speed => round(rpm),
            WheelCommand::Go | WheelCommand::Multi if max > 0.0 => {
                round(rpm / max * f32::from(GO_LIMIT))
            }
            WheelCommand::Go | WheelCommand::Multi => 0,
        }
    }
}

/// Nearest integer, halves away from zero (`as` saturates).
fn round(x: f32) -> i32 {
    (if x < 0.0 { x - 0.5 } else { x + 0.5 }) as i32
}

/// A reply that went wrong, without the serial port's error type: what
/// [`Roboteq::service`] counts, and [`Error::Unreliable`] names.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BadReply {
    /// As [`Error::Timeout`].
    Timeout(Command),
    /// As [`Error::Truncated`].
    Truncated(Command),
    /// As [`Error::Reply`].
    Reply(Command, ReplyError),
    /// As [`Error::Unexpected`].
    Unexpected(Command),
}

impl fmt::Display for BadReply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BadReply::Timeout(c) => write!(f, "motor controller did not answer `{c}` in time"),
            BadReply::Truncated(c) => write!(f, "motor controller's reply to `{c}` was cut off"),
            BadReply::Reply(c, e) => write!(f, "motor controller's reply to `{c}`: {e}"),
            BadReply::Unexpected(c) => {
                write!(f, "motor controller's reply does not answer `{c}`")
            }
        }
    }
}

/// What went wrong talking to the controller. `E` is the serial port's error.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error<E> {
    /// The serial port failed to read or write.
    Serial(E),
    /// The controller answered `-` to this command.
    Rejected(Command),
    /// No reply to this command by its deadline.
    Timeout(Command),
    /// Part of a reply line to this command arrived, but not its end, by the deadline.
    Truncated(Command),
    /// The reply line to this command could not be parsed.
    Reply(Command, ReplyError),
    /// A well-formed line that does not answer this command: `+` to a query, values to a
    /// command, another query's key, the wrong number or range of values, another command's
    /// echo.
    Unexpected(Command),
    /// The controller reports faults (from the latest `?FF`, through [`DriveAt`]).
    Fault(FaultFlags),
    /// [`MAX_PENDING`] replies are already outstanding; nothing was queued.
    Busy,
    /// A wheel speed was NaN; nothing was sent.
    InvalidSpeed,
    /// [`Config::bad_replies`] bad replies within [`Config::bad_reply_window_ms`]: the link is
    /// too noisy or the controller too slow to drive on. `last` is the one that tipped it.
    Unreliable {
        /// How many, within `window_ms`.
        count: u8,
        /// The window, ms.
        window_ms: u16,
        /// The latest.
        last: BadReply,
    },
}

impl<E> Error<E> {
    /// The reply that went wrong, for the errors [`Roboteq::service`] counts.
    pub fn bad_reply(&self) -> Option<BadReply> {
        match *self {
            Error::Timeout(c) => Some(BadReply::Timeout(c)),
            Error::Truncated(c) => Some(BadReply::Truncated(c)),
            Error::Reply(c, e) => Some(BadReply::Reply(c, e)),
            Error::Unexpected(c) => Some(BadReply::Unexpected(c)),
            _ => None,
        }
    }
}

impl<E: fmt::Debug> fmt::Display for Error<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Serial(e) => write!(f, "motor controller serial port: {e:?}"),
            Error::Rejected(c) => write!(f, "motor controller rejected `{c}`"),
            Error::Timeout(_) | Error::Truncated(_) | Error::Reply(..) | Error::Unexpected(_) => {
                match self.bad_reply() {
                    Some(bad) => bad.fmt(f),
                    None => Ok(()),
                }
            }
            Error::Fault(flags) => write!(f, "motor controller fault: {flags}"),
            Error::Busy => write!(f, "too many motor controller replies outstanding"),
            Error::InvalidSpeed => write!(f, "wheel speed is NaN"),
            Error::Unreliable {
                count,
                window_ms,
                last,
            } => write!(
                f,
                "{count} bad replies from the motor controller within {window_ms} ms, the \
                 last: {last}"
            ),
        }
    }
}

impl<E: fmt::Debug> core::error::Error for Error<E> {}

impl<E: serial::Error> hal::Error for Error<E> {
    fn kind(&self) -> ErrorKind {
        match self {
            Error::Serial(e) => match e.kind() {
                serial::ErrorKind::Overrun
                | serial::ErrorKind::FrameFormat
                | serial::ErrorKind::Parity
                | serial::ErrorKind::Noise => ErrorKind::Protocol,
                _ => ErrorKind::Other,
            },
            Error::Rejected(_) | Error::Reply(..) | Error::Unexpected(_) => ErrorKind::Protocol,
            Error::Timeout(_) | Error::Truncated(_) => ErrorKind::Timeout,
            Error::Unreliable { .. } => ErrorKind::Protocol,
            Error::Fault(_) => ErrorKind::Fault,
            Error::Busy | Error::InvalidSpeed => ErrorKind::Other,
        }
    }
}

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
    /// module docs for clamping.
    pub fn set_wheels(&mut self, speeds: WheelSpeeds, now: Instant) -> Result<(), Error<E>> {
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

    /// The driver as a [`Drive`] at time `now`, for one [`Guide::step`](crate::guide::Guide::step).
    pub fn at(&mut self, now: Instant) -> DriveAt<'_, S> {
        DriveAt { driver: self, now }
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

/// A [`Roboteq`] with the current time, as the [`Drive`] of one guide step.
///
/// Each call first [services](Roboteq::service) the replies of earlier commands, then queues
/// its own: `set_wheels` per [`Roboteq::set_wheels`], `stop` as [`Roboteq::stop_all`]
/// (`!MS 1`, `!MS 2`), which is queued even when servicing failed.
pub struct DriveAt<'a, S> {
    driver: &'a mut Roboteq<S>,
    now: Instant,
}

impl<S, E> Drive for DriveAt<'_, S>
where
    S: Read<u8, Error = E> + Write<u8, Error = E>,
    E: serial::Error,
{
    type Error = Error<E>;

    fn set_wheels(&mut self, speeds: WheelSpeeds) -> Result<(), Error<E>> {
        self.driver.service(self.now)?;
        self.driver.set_wheels(speeds, self.now)
    }

    fn stop(&mut self) -> Result<(), Error<E>> {
        let serviced = self.driver.service(self.now);
        self.driver.stop_all(self.now)?;
        serviced
    }
}
