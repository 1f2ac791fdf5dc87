//! The control law: direction on the unit circle → wheel speeds (`docs/control.md`).

use super::RobotConfig;
use crate::hal::WheelSpeeds;

/// Wheel RPM for a direction `(linear, angular)`: `v = l * v_max`, `w = a * w_max`,
/// `v_left = v - w b / 2`, `v_right = v + w b / 2`, `rpm = v / (π d) * 60`, clamped to
/// `±max_rpm` (both wheels scaled together, so the curvature is kept). A turn past
/// `lateral_accel` is slowed first ([`lateral_factor`]).
pub fn wheel_targets(linear: f32, angular: f32, c: &RobotConfig) -> WheelSpeeds {
    let (l, a) = (finite_or_zero(linear), finite_or_zero(angular));
    wheels(l * c.v_max, a * c.w_max, c)
}

/// Wheel RPM for a direction given at reference speeds `(v_ref, w_ref)`: the curvature it
/// means there, `a w_ref / (l v_ref)`, is kept, and the speed scaled to `v_max`:
/// `v = l * v_max`, `w = a * w_ref * v_max / v_ref`. A turn faster than `w_max` slows both
/// (the curvature is still kept). A network's output is such a direction: its demonstrations
/// were labelled at fixed speeds, so at another `v_max` plain [`wheel_targets`] would turn
/// too little (faster) or too much (slower) for the same line.
pub fn wheel_targets_at(
    linear: f32,
    angular: f32,
    reference: (f32, f32),
    c: &RobotConfig,
) -> WheelSpeeds {
    let (l, a) = (finite_or_zero(linear), finite_or_zero(angular));
    let (v_ref, w_ref) = reference;
    if !(v_ref.is_finite() && v_ref > 0.0 && w_ref.is_finite() && w_ref > 0.0) {
        return wheel_targets(l, a, c);
    }
    let scale = c.v_max / v_ref;
    let (mut v, mut w) = (l * c.v_max, a * w_ref * scale);
    if w.abs() > c.w_max {
        let k = c.w_max / w.abs();
        v *= k;
        w *= k;
    }
    wheels(v, w, c)
}

fn wheels(v: f32, w: f32, c: &RobotConfig) -> WheelSpeeds {
    let k = lateral_factor(v, w, c);
    let (v, w) = (v * k, w * k);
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

/// The factor (0..=1) that keeps a turn's lateral acceleration `|v·w|` within
/// `lateral_accel`: both speeds scaled by `sqrt(lateral_accel / |v·w|)`, so the curvature is
/// kept; 1 when the limit is off (0) or not reached.
pub fn lateral_factor(v: f32, w: f32, c: &RobotConfig) -> f32 {
    let accel = (v * w).abs();
    if c.lateral_accel > 0.0 && accel > c.lateral_accel {
        sqrt(c.lateral_accel / accel)
    } else {
        1.0
    }
}

/// Square root for the no_std core: micromath's fast approximation (up to about 5 % off),
/// refined by one Newton step, which brings it within 0.2 % (`tests`, below).
pub(crate) fn sqrt(x: f32) -> f32 {
    let approx = micromath::F32Ext::sqrt(x);
    0.5 * (approx + x / approx)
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
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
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
    fn a_direction_at_reference_speeds_keeps_its_curvature_at_any_speed() {
        let slow = RobotConfig::default();
        // At the reference speeds themselves, nothing changes.
        assert_eq!(
            wheel_targets_at(0.6, 0.3, (0.5, 1.5), &slow),
            wheel_targets(0.6, 0.3, &slow)
        );
        // Twice as fast: v = 0.6 m/s, w = 0.3 * 1.5 * 2 = 0.9 rad/s; the curvature 1.5 /m of
        // the reference is kept, where plain wheel_targets would give 0.45 / 0.6 = 0.75 /m.
        let fast = RobotConfig {
            v_max: 1.0,
            max_rpm: 500.0,
            ..slow
        };
        let rpm = 60.0 / (core::f32::consts::PI * 0.25);
        let t = wheel_targets_at(0.6, 0.3, (0.5, 1.5), &fast);
        assert!(close(t.left_rpm, (0.6 - 0.9 * 0.2) * rpm), "{t:?}");
        assert!(close(t.right_rpm, (0.6 + 0.9 * 0.2) * rpm), "{t:?}");
        let plain = wheel_targets(0.6, 0.3, &fast);
        assert!(
            close(plain.right_rpm, (0.6 + 0.45 * 0.2) * rpm),
            "{plain:?}"
        );
        // A turn beyond w_max slows down and keeps the curvature: w 0.5 * 1.5 * 2 = 1.5 > 1.2.
        let capped = RobotConfig { w_max: 1.2, ..fast };
        let t = wheel_targets_at(0.2, 0.5, (0.5, 1.5), &capped);
        let (v, w) = (0.2 * 1.2 / 1.5, 1.2);
        assert!(close(t.right_rpm, (v + w * 0.2) * rpm), "{t:?}");
        assert!(close(t.left_rpm, (v - w * 0.2) * rpm), "{t:?}");
    }

    #[test]
    fn the_refined_square_root_is_within_0_2_percent() {
        for i in 1..=100_000 {
            let x = i as f32 * 1e-3;
            let exact = (x as f64).sqrt();
            let err = ((sqrt(x) as f64 - exact) / exact).abs();
            assert!(err < 2e-3, "sqrt({x}): relative error {err}");
        }
    }

    #[test]
    fn a_turn_past_the_lateral_limit_is_driven_slower_on_the_same_curvature() {
        let rpm = 60.0 / (core::f32::consts::PI * 0.25);
        let free = RobotConfig {
            v_max: 1.0,
            max_rpm: 500.0,
            lateral_accel: 0.0,
            ..RobotConfig::default()
        };
        let limited = RobotConfig {
            lateral_accel: 0.8,
            ..free
        };
        // v 0.9 m/s, w 1.2 rad/s: 1.08 m/s² > 0.8, so both are scaled by sqrt(0.8 / 1.08).
        let k = (0.8f32 / 1.08).sqrt();
        let near = |a: f32, b: f32| (a - b).abs() <= 2e-4 * b.abs();
        let t = wheel_targets(0.9, 0.8, &limited);
        assert!(near(t.left_rpm, k * (0.9 - 1.2 * 0.2) * rpm), "{t:?}");
        assert!(near(t.right_rpm, k * (0.9 + 1.2 * 0.2) * rpm), "{t:?}");
        // The turn now makes exactly the limit: (k v)(k w) = 0.8.
        let (v, w) = (
            (t.left_rpm + t.right_rpm) / 2.0 / rpm,
            (t.right_rpm - t.left_rpm) / 0.4 / rpm,
        );
        assert!((v * w - 0.8).abs() < 1e-3, "{v} {w}");
        // A gentler turn, a straight line and a turn in place are left as they are, and 0
        // turns the limit off.
        for (l, a) in [(0.9, 0.3), (1.0, 0.0), (0.0, 1.0)] {
            assert_eq!(
                wheel_targets(l, a, &limited),
                wheel_targets(l, a, &free),
                "{l} {a}"
            );
        }
        // Directions at reference speeds go through the same limit.
        let t = wheel_targets_at(0.95, 0.3, (0.5, 1.5), &limited);
        let f = wheel_targets_at(0.95, 0.3, (0.5, 1.5), &free);
        assert!(
            t.right_rpm < f.right_rpm && close(t.left_rpm / t.right_rpm, f.left_rpm / f.right_rpm)
        );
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
