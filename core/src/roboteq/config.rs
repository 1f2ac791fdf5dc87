//! Wiring and protocol settings: which channel is which wheel, inversion, command form,
//! limits and reply timing.

use super::command::{Channel, GO_LIMIT};
use super::status::MaxRpm;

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
    /// Serial watchdog armed by [`Roboteq::setup`](super::Roboteq::setup), ms (0 disables
    /// it). Default 500.
    pub watchdog_ms: u16,
    /// Whether [`Roboteq::setup`](super::Roboteq::setup) also reads `~MXRPM` into
    /// [`Config::max_rpm`]. Default `false`.
    pub read_max_rpm: bool,
    /// How long a reply may take, ms. Default 50.
    pub reply_timeout_ms: u16,
    /// This many bad replies (garbled, cut off, late, misplaced) within
    /// [`Config::bad_reply_window_ms`] are [`Error::Unreliable`](super::Error::Unreliable);
    /// fewer are counted and survived. 1 makes the first one an error; at most
    /// [`MAX_BAD_REPLIES`](super::MAX_BAD_REPLIES) (larger counts as that). Default 3.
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

    pub(super) fn inverted(&self, side: Side) -> bool {
        match side {
            Side::Left => self.invert_left,
            Side::Right => self.invert_right,
        }
    }

    pub(super) fn side_max_rpm(&self, side: Side) -> u16 {
        match side {
            Side::Left => self.max_rpm.left,
            Side::Right => self.max_rpm.right,
        }
    }

    pub(super) fn undo_inversion(&self, side: Side, rpm: i32) -> i32 {
        if self.inverted(side) {
            rpm.saturating_neg()
        } else {
            rpm
        }
    }

    /// The value sent for `side` at `rpm`: RPM for `!S`, else -1000..=1000.
    pub(super) fn wire_value(&self, side: Side, rpm: f32) -> i32 {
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
pub(super) fn round(x: f32) -> i32 {
    (if x < 0.0 { x - 0.5 } else { x + 0.5 }) as i32
}
