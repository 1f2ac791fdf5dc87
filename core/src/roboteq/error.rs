//! What can go wrong talking to the controller, and how it maps onto the HAL's
//! [`ErrorKind`].

use core::fmt;

use embedded_hal_nb::serial;

use super::command::Command;
use super::reply::ReplyError;
use super::status::FaultFlags;
use crate::hal::{self, ErrorKind};

/// A reply that went wrong, without the serial port's error type: what
/// [`Roboteq::service`](super::Roboteq::service) counts, and [`Error::Unreliable`] names.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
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
#[non_exhaustive]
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
    /// The controller reports faults: the latest `?FF` answer, as
    /// [`Roboteq::service`](super::Roboteq::service) (and so the guide's drive) reports it.
    Fault(FaultFlags),
    /// [`MAX_PENDING`](super::MAX_PENDING) replies are already outstanding; nothing was queued.
    Busy,
    /// A wheel speed was NaN; nothing was sent.
    InvalidSpeed,
    /// [`Config::bad_replies`](super::Config::bad_replies) bad replies within
    /// [`Config::bad_reply_window_ms`](super::Config::bad_reply_window_ms): the link is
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
    /// The reply that went wrong, for the errors
    /// [`Roboteq::service`](super::Roboteq::service) counts.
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
