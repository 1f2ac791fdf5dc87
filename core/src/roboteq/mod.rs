//! Roboteq motor controller over its ASCII serial protocol (`docs/roboteq.md`).
//!
//! [`Roboteq`] drives any `embedded_hal_nb::serial::{Read<u8>, Write<u8>}` — a microcontroller
//! UART or a Linux serial port — without allocating and without reading a clock.
//!
//! # Design: queued commands, polled replies, time passed in
//!
//! Every method is non-blocking and takes `now` ([`Instant`](crate::hal::Instant), the
//! caller's clock):
//!
//! 1. Commands are **queued**: [`Roboteq::setup`], [`Roboteq::queue_wheels`],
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
//! [`Roboteq`] is itself the [`Drive`](crate::hal::Drive) of
//! [`Guide::step`](crate::guide::Guide::step), which passes in the loop's `now`: each
//! `Drive::set_wheels` / `Drive::stop` first collects the replies to the previous cycle's
//! commands ([`Roboteq::service`]) — so a rejection, too many bad replies, or a fault flag
//! reported by the latest `?FF` surfaces one cycle later as the drive's error, and the guide
//! stops — then queues the new commands ([`Roboteq::queue_wheels`], [`Roboteq::stop_all`]).
//! The controller's own serial watchdog (`^RWD`, armed by [`Roboteq::setup`]) stops the
//! motors if the commands stop coming.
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
//! guide's `Drive` calls) counts them instead ([`Roboteq::bad_replies`]): only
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

//!
//! # Layout
//!
//! [`command`](Command) formats what is sent, [`reply`](parse_line) parses each line that
//! comes back, [`status`](Response) decodes query answers; `config` holds the wiring
//! ([`Config`]), `error` what can go wrong ([`Error`]), and `driver` the [`Roboteq`] that ties
//! them together.

mod command;
mod config;
mod driver;
mod error;
mod reply;
mod status;

pub use command::{Channel, Command, Encoded, GO_LIMIT, MAX_COMMAND_LEN, Query, RPM_LIMIT};
pub use config::{Config, Side, WheelCommand};
pub use driver::Roboteq;
pub use error::{BadReply, Error};
pub use reply::{LineBuffer, MAX_KEY, MAX_LINE, MAX_VALUES, Reply, ReplyError, Values, parse_line};
pub use status::{FaultFlags, MaxRpm, MotorAmps, Response, Telemetry, Temperatures, Voltages};

/// Most replies outstanding at once (four cycles of two per-channel commands).
pub const MAX_PENDING: usize = 8;

/// Most bytes one [`Roboteq::poll`] reads, so a babbling line cannot hold the caller.
pub const MAX_READ_PER_POLL: usize = 256;

/// Largest [`Config::bad_replies`]: the driver remembers this many bad replies' times.
pub const MAX_BAD_REPLIES: usize = 16;
