//! `robot.json`: the core [`RobotConfig`] fields at the top level, and the motor controller's
//! wiring and protocol in an optional `"motor"` object. Missing fields keep their defaults;
//! an unknown motor field or a value out of range is an error naming it.
//!
//! ```json
//! { "v_max": 0.5, "track_width": 0.40, "wheel_diameter": 0.25, "max_rpm": 120,
//!   "motor": { "baud": 115200, "left_channel": 1, "invert_left": false, "invert_right": true,
//!              "command": "speed", "max_rpm": [3000, 3000], "read_max_rpm": false,
//!              "watchdog_ms": 500, "reply_timeout_ms": 50,
//!              "bad_replies": 3, "bad_reply_window_ms": 1000 } }
//! ```
//!
//! `motor.bad_replies` bad replies (garbled, cut off, later than `reply_timeout_ms`) within
//! `motor.bad_reply_window_ms` stop the run; fewer are counted and the driver resynchronises
//! (`docs/roboteq.md`).
//!
//! `motor.max_rpm` is the controller's own `MXRPM` (what `!G 1000` means, and the driver's
//! last clamp); the top-level `max_rpm` is the robot's speed limit the guide keeps to.

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use serde::Deserialize;
use trajguide_core::control::RobotConfig;
use trajguide_core::roboteq::{self, Channel, MaxRpm, WheelCommand};

/// Shortest serial watchdog accepted, ms: a few loop periods.
pub const MIN_WATCHDOG_MS: u16 = 100;

/// The motor controller's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorSettings {
    /// Serial bits per second.
    pub baud: u32,
    /// The driver's wiring and protocol settings.
    pub roboteq: roboteq::Config,
}

impl Default for MotorSettings {
    fn default() -> MotorSettings {
        MotorSettings {
            baud: 115_200,
            roboteq: roboteq::Config::default(),
        }
    }
}

/// The `"motor"` object as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct MotorJson {
    baud: u32,
    left_channel: u8,
    invert_left: bool,
    invert_right: bool,
    command: String,
    max_rpm: [u16; 2],
    read_max_rpm: bool,
    watchdog_ms: u16,
    reply_timeout_ms: u16,
    bad_replies: u8,
    bad_reply_window_ms: u16,
}

impl Default for MotorJson {
    fn default() -> MotorJson {
        let c = roboteq::Config::default();
        MotorJson {
            baud: 115_200,
            left_channel: c.left_channel.number(),
            invert_left: c.invert_left,
            invert_right: c.invert_right,
            command: "speed".into(),
            max_rpm: [c.max_rpm.left, c.max_rpm.right],
            read_max_rpm: c.read_max_rpm,
            watchdog_ms: c.watchdog_ms,
            reply_timeout_ms: c.reply_timeout_ms,
            bad_replies: c.bad_replies,
            bad_reply_window_ms: c.bad_reply_window_ms,
        }
    }
}

/// Reads `path`, or the defaults without one.
pub fn read(path: Option<&Path>) -> Result<(RobotConfig, MotorSettings)> {
    let Some(path) = path else {
        return Ok((RobotConfig::default(), MotorSettings::default()));
    };
    let bytes = crate::paths::read(path)?;
    parse(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Parses robot.json text.
pub fn parse(bytes: &[u8]) -> Result<(RobotConfig, MotorSettings)> {
    let mut value: serde_json::Value = serde_json::from_slice(bytes)?;
    let Some(object) = value.as_object_mut() else {
        bail!("expected a JSON object");
    };
    let motor = object.remove("motor");
    super::strict::check(object)?;
    // The core parses the rest (its own defaults and range checks).
    let robot = RobotConfig::from_json(&serde_json::to_vec(object)?).map_err(|e| anyhow!("{e}"))?;
    let motor = match motor {
        None => MotorSettings::default(),
        Some(m) => motor_settings(serde_json::from_value(m).map_err(|e| anyhow!("motor: {e}"))?)?,
    };
    Ok((robot, motor))
}

fn motor_settings(m: MotorJson) -> Result<MotorSettings> {
    let mut c = roboteq::Config::default();
    c.left_channel = match m.left_channel {
        1 => Channel::One,
        2 => Channel::Two,
        n => bail!("motor.left_channel: {n} is not 1 or 2"),
    };
    c.invert_left = m.invert_left;
    c.invert_right = m.invert_right;
    c.command = match m.command.as_str() {
        "speed" => WheelCommand::Speed,
        "go" => WheelCommand::Go,
        "multi" => WheelCommand::Multi,
        other => bail!("motor.command: `{other}` is not speed, go or multi"),
    };
    if m.max_rpm.contains(&0) {
        bail!("motor.max_rpm: {:?} must be positive", m.max_rpm);
    }
    c.max_rpm = MaxRpm {
        left: m.max_rpm[0],
        right: m.max_rpm[1],
    };
    c.read_max_rpm = m.read_max_rpm;
    // The watchdog is what stops the motors when trajguide itself dies or hangs: never off, and
    // not so short that one slow cycle trips it.
    if m.watchdog_ms < MIN_WATCHDOG_MS {
        bail!(
            "motor.watchdog_ms: {} is below {MIN_WATCHDOG_MS} (0 would turn the controller's serial \
             watchdog off, and the motors would keep running if trajguide died)",
            m.watchdog_ms
        );
    }
    c.watchdog_ms = m.watchdog_ms;
    if m.reply_timeout_ms == 0 {
        bail!("motor.reply_timeout_ms must be positive");
    }
    c.reply_timeout_ms = m.reply_timeout_ms;
    if !(1..=roboteq::MAX_BAD_REPLIES).contains(&usize::from(m.bad_replies)) {
        bail!(
            "motor.bad_replies: {} is not 1 to {} (1: the first bad reply stops the run)",
            m.bad_replies,
            roboteq::MAX_BAD_REPLIES
        );
    }
    c.bad_replies = m.bad_replies;
    // A window shorter than a reply's timeout could never hold two timeouts.
    if m.bad_reply_window_ms < m.reply_timeout_ms {
        bail!(
            "motor.bad_reply_window_ms: {} is below reply_timeout_ms ({})",
            m.bad_reply_window_ms,
            m.reply_timeout_ms
        );
    }
    c.bad_reply_window_ms = m.bad_reply_window_ms;
    if m.baud == 0 {
        bail!("motor.baud must be positive");
    }
    Ok(MotorSettings {
        baud: m.baud,
        roboteq: c,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motor_section_overrides_defaults_and_names_bad_fields() {
        let (robot, motor) = parse(
            br#"{"v_max": 0.8, "motor": {"left_channel": 2, "invert_right": true,
                "command": "go", "max_rpm": [1000, 2000], "watchdog_ms": 300,
                "bad_replies": 5, "bad_reply_window_ms": 2000}}"#,
        )
        .unwrap();
        assert_eq!(robot.v_max, 0.8);
        assert_eq!(robot.track_width, RobotConfig::default().track_width);
        let c = motor.roboteq;
        assert_eq!(
            (c.left_channel, c.invert_left, c.invert_right, c.command),
            (Channel::Two, false, true, WheelCommand::Go)
        );
        assert_eq!(
            (c.max_rpm.left, c.max_rpm.right, c.watchdog_ms),
            (1000, 2000, 300)
        );
        assert_eq!((c.bad_replies, c.bad_reply_window_ms), (5, 2000));
        assert_eq!(motor.baud, 115_200);
        // The defaults: 3 bad replies within 1 s.
        let c = parse(b"{}").unwrap().1.roboteq;
        assert_eq!((c.bad_replies, c.bad_reply_window_ms), (3, 1000));
        // No motor section: the driver's defaults.
        assert_eq!(parse(b"{}").unwrap().1, MotorSettings::default());
        for (json, want) in [
            (&br#"{"motor": {"left_chanel": 2}}"#[..], "left_chanel"),
            (br#"{"motor": {"left_channel": 3}}"#, "left_channel: 3"),
            (br#"{"motor": {"command": "fast"}}"#, "`fast`"),
            (br#"{"motor": {"max_rpm": [0, 10]}}"#, "max_rpm"),
            (br#"{"motor": {"watchdog_ms": 0}}"#, "watchdog off"),
            (br#"{"motor": {"bad_replies": 0}}"#, "bad_replies: 0"),
            (br#"{"motor": {"bad_replies": 17}}"#, "bad_replies: 17"),
            (
                br#"{"motor": {"bad_reply_window_ms": 10}}"#,
                "bad_reply_window_ms",
            ),
            (br#"{"motor": {"bad_replys": 3}}"#, "bad_replys"),
            (br#"{"v_max": -1}"#, "v_max"),
            (b"[1]", "object"),
        ] {
            let e = parse(json).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
    }
}
