//! # trajguide-hal-mock
//!
//! Scripted mocks of the HAL traits of `trajguide-core`, for host tests of the real
//! [`Guide`](trajguide_core::guide::Guide):
//!
//! - [`ScriptedCamera`] — returns the frames and errors it was given, in order, then nothing;
//! - [`RecordingDrive`] — records every command and can fail on cue;
//! - [`MockPin`] — an e-stop input whose level the test sets;
//! - [`FakeClock`] — time that only moves when the test says so;
//! - [`ScriptedSerial`] — a serial port that records what is written and plays back scripted
//!   replies, for the Roboteq driver;
//! - [`emulator`] — a Roboteq controller that follows the protocol, pure or on a pty in a
//!   thread, for end-to-end tests over a real serial port;
//! - [`pty`] — a pseudo-terminal pair, the serial line between the two;
//!
//! and [`sim`], a simulated world behind the same traits (tracks, camera renderer, physics,
//! expert demonstrator, metrics).
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod emulator;
#[cfg(unix)]
pub mod pty;
pub mod serial;
pub mod sim;

pub use serial::ScriptedSerial;

use std::collections::VecDeque;
use std::convert::Infallible;

use trajguide_core::hal::{Camera, Captured, Drive, ErrorKind, Instant, WheelSpeeds};
use trajguide_core::{Frame, PixelFormat};

/// One scripted camera event.
#[derive(Clone, Debug)]
pub enum Shot {
    /// A frame captured at the given time.
    Frame {
        /// Pixels.
        data: Vec<u8>,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Layout.
        format: PixelFormat,
        /// Capture time.
        at: Instant,
    },
    /// Nothing new this poll.
    Nothing,
    /// An error of this kind.
    Fail(ErrorKind),
}

/// A camera that plays a script: one event per `poll_frame`, then `WouldBlock` forever.
#[derive(Debug, Default)]
pub struct ScriptedCamera {
    script: VecDeque<Shot>,
    current: Option<Shot>,
}

impl ScriptedCamera {
    /// A camera that will play `script`.
    pub fn new(script: impl IntoIterator<Item = Shot>) -> ScriptedCamera {
        ScriptedCamera {
            script: script.into_iter().collect(),
            current: None,
        }
    }

    /// Appends an event.
    pub fn push(&mut self, shot: Shot) {
        self.script.push_back(shot);
    }
}

impl Camera for ScriptedCamera {
    type Error = ErrorKind;

    fn poll_frame(&mut self, _now: Instant) -> nb::Result<Captured<'_>, ErrorKind> {
        self.current = self.script.pop_front();
        match &self.current {
            Some(Shot::Frame {
                data,
                width,
                height,
                format,
                at,
            }) => {
                let frame = Frame::new(data, *width, *height, *format)
                    .map_err(|_| nb::Error::Other(ErrorKind::Protocol))?;
                Ok(Captured {
                    frame,
                    timestamp: *at,
                })
            }
            Some(Shot::Fail(kind)) => Err(nb::Error::Other(*kind)),
            Some(Shot::Nothing) | None => Err(nb::Error::WouldBlock),
        }
    }
}

/// What the drive was told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveCall {
    /// `set_wheels`.
    Set(WheelSpeeds),
    /// `stop`.
    Stop,
}

/// A drive that records its calls and fails the calls numbered in `fail_on` (0-based).
#[derive(Debug, Default)]
pub struct RecordingDrive {
    /// Every call, in order (failed ones included).
    pub calls: Vec<DriveCall>,
    /// Call numbers that fail, and how.
    pub fail_on: Vec<(usize, ErrorKind)>,
}

impl RecordingDrive {
    fn record(&mut self, call: DriveCall) -> Result<(), ErrorKind> {
        let n = self.calls.len();
        self.calls.push(call);
        match self.fail_on.iter().find(|(i, _)| *i == n) {
            Some((_, kind)) => Err(*kind),
            None => Ok(()),
        }
    }

    /// The last call.
    pub fn last(&self) -> Option<DriveCall> {
        self.calls.last().copied()
    }
}

impl Drive for RecordingDrive {
    type Error = ErrorKind;

    fn set_wheels(&mut self, speeds: WheelSpeeds, _now: Instant) -> Result<(), ErrorKind> {
        self.record(DriveCall::Set(speeds))
    }

    fn stop(&mut self, _now: Instant) -> Result<(), ErrorKind> {
        self.record(DriveCall::Stop)
    }
}

/// An input pin whose level the test sets.
#[derive(Debug, Default, Clone, Copy)]
pub struct MockPin {
    /// Current level.
    pub high: bool,
}

impl embedded_hal::digital::ErrorType for MockPin {
    type Error = Infallible;
}

impl embedded_hal::digital::InputPin for MockPin {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(self.high)
    }

    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(!self.high)
    }
}

/// Monotonic time under the test's control.
#[derive(Debug, Default, Clone, Copy)]
pub struct FakeClock {
    now: Instant,
}

impl FakeClock {
    /// The current time.
    pub fn now(&self) -> Instant {
        self.now
    }

    /// Moves time forward by `ms` milliseconds and returns the new time.
    pub fn advance_ms(&mut self, ms: u64) -> Instant {
        self.now = Instant(self.now.0 + ms * 1000);
        self.now
    }
}
