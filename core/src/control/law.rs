//! The control law: direction on the unit circle → wheel speeds.

use super::RobotConfig;
use crate::hal::WheelSpeeds;

/// Wheel RPM for a direction `(linear, angular)`: `v = l * v_max`, `w = a * w_max`,
/// `v_left = v - w b / 2`, `v_right = v + w b / 2`, `rpm = v / (π d) * 60`, clamped to
/// `±max_rpm` (both wheels scaled together, so the curvature is kept).
pub fn wheel_targets(linear: f32, angular: f32, c: &RobotConfig) -> WheelSpeeds {
    let (l, a) = (finite_or_zero(linear), finite_or_zero(angular));
    let v = l * c.v_max;
    let w = a * c.w_max;
    let to_rpm = 60.0 / (core::f32::consts::PI * c.wheel_diameter);
    let left = (v - w * c.track_width / 2.0) * to_rpm;
    let right = (v + w * c.track_width / 2.0) * to_rpm;
    let peak = left.abs().max(right.abs());
    let scale = if peak > c.max_rpm {
        c.max_rpm / peak
    } else {
        1.0
    };
    WheelSpeeds {
        left_rpm: left * scale,
        right_rpm: right * scale,
    }
}

fn finite_or_zero(x: f32) -> f32 {
    if x.is_finite() {
        x.clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

/// Moves `current` towards `target` by at most `max_step` RPM per wheel.
pub fn rate_limit(current: WheelSpeeds, target: WheelSpeeds, max_step: f32) -> WheelSpeeds {
    let step = |c: f32, t: f32| c + (t - c).clamp(-max_step, max_step);
    WheelSpeeds {
        left_rpm: step(current.left_rpm, target.left_rpm),
        right_rpm: step(current.right_rpm, target.right_rpm),
    }
}

/// The stateful part of the law: smoothing and acceleration limits between commands.
#[derive(Clone, Copy, Debug, Default)]
pub struct Shaper {
    smoothed: WheelSpeeds,
    output: WheelSpeeds,
}

impl Shaper {
    /// The last command produced.
    pub fn output(&self) -> WheelSpeeds {
        self.output
    }

    /// Next command towards `target`, `dt` seconds after the previous one.
    pub fn next(&mut self, target: WheelSpeeds, dt: f32, c: &RobotConfig) -> WheelSpeeds {
        let k = c.smoothing;
        self.smoothed = WheelSpeeds {
            left_rpm: k * self.smoothed.left_rpm + (1.0 - k) * target.left_rpm,
            right_rpm: k * self.smoothed.right_rpm + (1.0 - k) * target.right_rpm,
        };
        self.output = rate_limit(self.output, self.smoothed, c.max_accel_rpm_s * dt.max(0.0));
        self.output
    }

    /// Slows towards zero at `decel_rpm_s`.
    pub fn decelerate(&mut self, dt: f32, c: &RobotConfig) -> WheelSpeeds {
        self.output = rate_limit(self.output, WheelSpeeds::ZERO, c.decel_rpm_s * dt.max(0.0));
        self.smoothed = self.output;
        self.output
    }

    /// Stops at once (e-stop, faults).
    pub fn halt(&mut self) -> WheelSpeeds {
        *self = Shaper::default();
        WheelSpeeds::ZERO
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-3
    }

    #[test]
    fn straight_and_turning() {
        let c = RobotConfig::default();
        let s = wheel_targets(1.0, 0.0, &c);
        // 0.5 m/s on 0.25 m wheels: 0.5 / (π 0.25) * 60 = 38.197 RPM.
        assert!(
            close(s.left_rpm, 38.197) && close(s.right_rpm, 38.197),
            "{s:?}"
        );
        let t = wheel_targets(0.6, 0.8, &c);
        // v = 0.3, w = 1.2: left 0.3 - 0.24 = 0.06 m/s, right 0.54 m/s.
        assert!(
            close(t.left_rpm, 0.06 * 60.0 / (core::f32::consts::PI * 0.25)),
            "{t:?}"
        );
        assert!(
            close(t.right_rpm, 0.54 * 60.0 / (core::f32::consts::PI * 0.25)),
            "{t:?}"
        );
        assert_eq!(wheel_targets(f32::NAN, 0.0, &c), WheelSpeeds::ZERO);
    }

    #[test]
    fn clamping_keeps_the_curvature() {
        let c = RobotConfig {
            max_rpm: 20.0,
            ..RobotConfig::default()
        };
        let s = wheel_targets(0.6, 0.8, &c);
        let free = wheel_targets(0.6, 0.8, &RobotConfig::default());
        assert!(close(s.right_rpm, 20.0));
        assert!(close(
            s.left_rpm / s.right_rpm,
            free.left_rpm / free.right_rpm
        ));
    }

    #[test]
    fn acceleration_is_limited() {
        let c = RobotConfig::default();
        let mut sh = Shaper::default();
        let target = wheel_targets(1.0, 0.0, &c);
        let first = sh.next(target, 0.1, &c);
        assert!(close(first.left_rpm, 12.0), "{first:?}"); // 120 RPM/s for 0.1 s
        for _ in 0..10 {
            sh.next(target, 0.1, &c);
        }
        assert!(close(sh.output().left_rpm, target.left_rpm));
        let slower = sh.decelerate(0.1, &c);
        assert!(close(slower.left_rpm, target.left_rpm - 15.0));
        assert_eq!(sh.halt(), WheelSpeeds::ZERO);
    }
}
