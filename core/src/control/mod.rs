//! From a steering direction to wheel speeds, safely.
//!
//! - [`RobotConfig`] — speeds, geometry and limits (JSON via `serde-json-core`, with defaults).
//! - [`law`] — `(linear, angular)` on the unit circle → v, w → differential-drive wheel RPM,
//!   clamped, acceleration-limited and optionally smoothed.
//! - [`baseline`] — a classical controller (line centroid → PID) for comparison and fallback.
//! - [`sight`] — whether a grid shows a line at all (not just "some cell set").
//! - [`ahead`] — how far the line in view bends, to slow before curves.
//! - [`safety`] — the state machine that holds, searches, slows or stops the robot and says why.

pub mod ahead;
pub mod baseline;
pub mod law;
pub mod safety;
pub mod sight;

pub use sight::{Edge, LineRule, LineTracker, Sight};

/// The robot's geometry, limits and safety timings. Units: metres, seconds, RPM.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[serde(default)]
#[non_exhaustive]
pub struct RobotConfig {
    /// Linear speed at `linear = 1` (m/s).
    pub v_max: f32,
    /// Angular speed at `angular = 1` (rad/s, positive = turn left).
    pub w_max: f32,
    /// Distance between the wheels' contact points (m).
    pub track_width: f32,
    /// Wheel diameter (m).
    pub wheel_diameter: f32,
    /// Largest wheel speed commanded (RPM).
    pub max_rpm: f32,
    /// Largest change of a wheel's speed per second (RPM/s).
    pub max_accel_rpm_s: f32,
    /// Exponential smoothing of the target speeds, 0 = none, towards 1 = heavy.
    pub smoothing: f32,
    /// After the line is lost, keep the last command this long (s) ...
    pub hold_s: f32,
    /// ... then slow down at this rate (RPM/s) to a stop.
    pub decel_rpm_s: f32,
    /// Stop when no frame arrived for this long (s).
    pub stale_s: f32,
    /// After the hold, turn in place towards the side the line was last seen on for at most
    /// this long (s) before slowing to a stop; 0 (the default) turns the search off.
    pub search_s: f32,
    /// ... turning at most this far (degrees) ...
    pub search_deg: f32,
    /// ... at this angular speed (rad/s).
    pub search_w: f32,
    /// When a grid counts as showing the line.
    pub line: LineRule,
    /// Slowing for the curve in view ([`ahead`]): the speed is cut by this fraction of `v_max`
    /// per unit of the line's bend; 0 turns it off.
    pub ahead_gain: f32,
    /// ... but not below this speed (m/s); at a `v_max` this low or lower nothing slows.
    pub ahead_min_v: f32,
    /// Largest lateral acceleration of a turn (m/s², [`law::lateral_factor`]): a sharper or
    /// faster turn is driven slower on the same curvature; 0 turns the limit off.
    pub lateral_accel: f32,
}

impl Default for RobotConfig {
    /// The paper's robot: 1.5 ft chassis (0.40 m track), wheelchair wheels (0.25 m), walking pace.
    fn default() -> RobotConfig {
        RobotConfig {
            v_max: 0.5,
            w_max: 1.5,
            track_width: 0.40,
            wheel_diameter: 0.25,
            max_rpm: 120.0,
            max_accel_rpm_s: 120.0,
            smoothing: 0.0,
            hold_s: 0.5,
            decel_rpm_s: 150.0,
            stale_s: 0.6,
            search_s: 0.0,
            search_deg: 90.0,
            search_w: 0.8,
            line: LineRule::default(),
            ahead_gain: AHEAD_GAIN,
            ahead_min_v: AHEAD_MIN_V,
            lateral_accel: LATERAL_ACCEL,
        }
    }
}

/// The default [`RobotConfig::ahead_gain`].
pub const AHEAD_GAIN: f32 = 1.0;

/// The default [`RobotConfig::lateral_accel`] (m/s²): the simulator's expert brakes for the
/// same figure. At the default speeds (0.5 m/s, 1.5 rad/s) no turn reaches it.
pub const LATERAL_ACCEL: f32 = 0.8;

/// The default [`RobotConfig::ahead_min_v`] (m/s).
pub const AHEAD_MIN_V: f32 = 0.35;

/// Why a robot configuration was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ConfigError {
    /// Malformed JSON or a field of the wrong type.
    Json(serde_json_core::de::Error),
    /// A value out of range (named).
    OutOfRange(&'static str),
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ConfigError::Json(e) => write!(f, "robot config JSON: {e}"),
            ConfigError::OutOfRange(field) => write!(f, "robot config: `{field}` is out of range"),
        }
    }
}

impl core::error::Error for ConfigError {}

impl RobotConfig {
    /// The speed factor (0..=1) for a tracked grid: how much to slow for the curve in view.
    pub fn ahead_factor(&self, grid: &crate::preprocess::Grid) -> f32 {
        ahead::bend(grid).map_or(1.0, |b| {
            ahead::speed_factor(b, self.ahead_gain, self.ahead_min_v, self.v_max)
        })
    }

    /// How long a search lasts: `search_s`, shortened so that turning at `search_w` never
    /// passes `search_deg` (0 when the search is off).
    pub fn search_duration_s(&self) -> f32 {
        self.search_s
            .min(self.search_deg.to_radians() / self.search_w)
    }

    /// Parses a JSON object; missing fields keep their defaults.
    pub fn from_json(json: &[u8]) -> Result<RobotConfig, ConfigError> {
        let (c, _): (RobotConfig, _) =
            serde_json_core::from_slice(json).map_err(ConfigError::Json)?;
        c.validate()
    }

    /// Checks every value is finite and in range.
    pub fn validate(self) -> Result<RobotConfig, ConfigError> {
        let positive = [
            ("v_max", self.v_max),
            ("w_max", self.w_max),
            ("track_width", self.track_width),
            ("wheel_diameter", self.wheel_diameter),
            ("max_rpm", self.max_rpm),
            ("max_accel_rpm_s", self.max_accel_rpm_s),
            ("decel_rpm_s", self.decel_rpm_s),
            ("stale_s", self.stale_s),
            ("search_deg", self.search_deg),
            ("search_w", self.search_w),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::OutOfRange(name));
            }
        }
        for (name, v) in [
            ("hold_s", self.hold_s),
            ("search_s", self.search_s),
            ("ahead_gain", self.ahead_gain),
            ("ahead_min_v", self.ahead_min_v),
            ("lateral_accel", self.lateral_accel),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::OutOfRange(name));
            }
        }
        self.line.validate().map_err(ConfigError::OutOfRange)?;
        if !(0.0..1.0).contains(&self.smoothing) {
            return Err(ConfigError::OutOfRange("smoothing"));
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_overrides_defaults_and_is_validated() {
        let c = RobotConfig::from_json(br#"{"v_max": 0.8, "hold_s": 1.0}"#).unwrap();
        assert_eq!(
            (c.v_max, c.hold_s, c.track_width),
            (0.8, 1.0, RobotConfig::default().track_width)
        );
        assert_eq!(
            RobotConfig::from_json(br#"{"v_max": -1}"#),
            Err(ConfigError::OutOfRange("v_max"))
        );
        assert_eq!(
            RobotConfig::from_json(br#"{"smoothing": 1.0}"#),
            Err(ConfigError::OutOfRange("smoothing"))
        );
        assert!(matches!(
            RobotConfig::from_json(br#"{"v_max": "fast"}"#),
            Err(ConfigError::Json(_))
        ));
    }
}
