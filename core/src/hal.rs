//! Hardware abstraction: what the guide needs from a camera, a drive and an e-stop input.
//!
//! Time is passed in, never read: [`Instant`] is microseconds on the caller's monotonic clock,
//! and every device call takes the loop's `now` ([`Camera::poll_frame`], [`Drive::set_wheels`],
//! [`Drive::stop`]) — a camera uses it for its frame schedule or capture timeout, a drive for
//! its reply deadlines — so one clock, real or a test's fake, times the camera, the drive and
//! the guide.
//! Device errors follow embedded-hal's shape — a `kind()` returning a `#[non_exhaustive]`
//! [`ErrorKind`] — so the Linux, mock and simulated HALs map their own errors onto it. The
//! e-stop is any `embedded_hal::digital::InputPin` (high = pressed unless configured otherwise).

use core::fmt;

use crate::frame::Frame;

/// A point in time, microseconds on the caller's monotonic clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Instant(pub u64);

impl Instant {
    /// From milliseconds.
    pub const fn from_millis(ms: u64) -> Instant {
        Instant(ms * 1000)
    }

    /// Seconds elapsed from `earlier` to `self` (0 if `earlier` is later).
    pub fn seconds_since(self, earlier: Instant) -> f32 {
        self.0.saturating_sub(earlier.0) as f32 * 1e-6
    }
}

/// What kind of device failure happened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ErrorKind {
    /// The device is gone (unplugged, port closed).
    Disconnected,
    /// The device did not answer in time.
    Timeout,
    /// The device answered something unexpected (garbled or rejected command).
    Protocol,
    /// The device reports a fault of its own (e.g. motor controller fault flags).
    Fault,
    /// Anything else.
    Other,
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ErrorKind::Disconnected => "device disconnected",
            ErrorKind::Timeout => "device timed out",
            ErrorKind::Protocol => "protocol error",
            ErrorKind::Fault => "device fault",
            ErrorKind::Other => "device error",
        })
    }
}

/// A device error: anything with a [`ErrorKind`].
pub trait Error: fmt::Debug {
    /// The kind of failure.
    fn kind(&self) -> ErrorKind;
}

impl Error for ErrorKind {
    fn kind(&self) -> ErrorKind {
        *self
    }
}

/// A frame and the time it was captured.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Captured<'a> {
    /// The frame, borrowed from the camera's buffer.
    pub frame: Frame<'a>,
    /// When it was captured.
    pub timestamp: Instant,
}

/// A camera delivering frames without blocking.
pub trait Camera {
    /// The camera's error type.
    type Error: Error;
    /// The newest frame at `now`, `nb::Error::WouldBlock` if none arrived since the last call.
    /// `now` is on the caller's clock and never earlier than at the previous call.
    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, Self::Error>;
}

/// Wheel speeds in revolutions per minute, positive = forward.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct WheelSpeeds {
    /// Left wheel.
    pub left_rpm: f32,
    /// Right wheel.
    pub right_rpm: f32,
}

impl WheelSpeeds {
    /// Both wheels stopped.
    pub const ZERO: WheelSpeeds = WheelSpeeds {
        left_rpm: 0.0,
        right_rpm: 0.0,
    };

    /// Whether both speeds are (almost) zero.
    pub fn is_stopped(&self) -> bool {
        self.left_rpm.abs() < 1e-3 && self.right_rpm.abs() < 1e-3
    }
}

/// A differential drive.
pub trait Drive {
    /// The drive's error type.
    type Error: Error;
    /// Commands both wheels at `now` (the caller's clock, as for [`Camera::poll_frame`]).
    fn set_wheels(&mut self, speeds: WheelSpeeds, now: Instant) -> Result<(), Self::Error>;
    /// Stops both motors at once at `now` (emergency path; may differ from commanding zero).
    fn stop(&mut self, now: Instant) -> Result<(), Self::Error>;
}
