//! The classical baseline: where is the line in the lower rows of the grid, and a PID on that
//! lateral offset. For comparison with the networks and as a fallback.

use crate::hal::Instant;
use crate::preprocess::Grid;

/// A PID line follower on the grid's lower rows.
#[derive(Clone, Copy, Debug)]
#[non_exhaustive]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Baseline {
    /// Proportional gain on the offset (offset in -1..1, output in -1..1).
    pub kp: f32,
    /// Integral gain.
    pub ki: f32,
    /// Derivative gain (per second).
    pub kd: f32,
    /// How many of the bottom rows to look at.
    pub rows: usize,
    /// Linear speed drops by this much per unit of |offset| ...
    pub slow_down: f32,
    /// ... but not below this.
    pub min_linear: f32,
    previous: Option<(f32, Instant)>,
    integral: f32,
}

impl Default for Baseline {
    fn default() -> Baseline {
        Baseline {
            kp: 1.2,
            ki: 0.0,
            kd: 0.15,
            rows: 12,
            slow_down: 0.6,
            min_linear: 0.3,
            previous: None,
            integral: 0.0,
        }
    }
}

impl Baseline {
    /// The line's lateral offset in the bottom `rows` rows: -1 = left edge, +1 = right edge,
    /// weighted towards nearer (lower) rows; `None` when no cell is set there.
    ///
    /// In each row only the run of set cells nearest the previous offset (the centre at first)
    /// counts, so a separate blob — clutter of a similar colour — does not pull the estimate.
    pub fn offset(&self, grid: &Grid) -> Option<f32> {
        let (w, h) = (grid.width(), grid.height());
        let half = (w as f32 - 1.0).max(1.0) / 2.0;
        let mut expect = self.previous.map_or(half, |(e, _)| e * half + half);
        let (mut sum, mut weight) = (0.0f32, 0.0f32);
        // From the nearest row upwards, following the line as it moves across the rows.
        for y in (h.saturating_sub(self.rows)..h).rev() {
            let mut best: Option<(f32, f32)> = None; // (distance, centre)
            let mut x = 0;
            while x < w {
                if !grid.get(x, y) {
                    x += 1;
                    continue;
                }
                let start = x;
                while x < w && grid.get(x, y) {
                    x += 1;
                }
                let centre = (start + x - 1) as f32 / 2.0;
                let d = (centre - expect).abs();
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, centre));
                }
            }
            if let Some((_, centre)) = best {
                let row_weight = 1.0 + (y + 1) as f32 / h as f32;
                sum += row_weight * centre;
                weight += row_weight;
                expect = centre;
            }
        }
        if weight == 0.0 {
            return None;
        }
        Some((sum / weight - half) / half)
    }

    /// Forgets the controller's history (after a stop).
    pub fn reset(&mut self) {
        self.previous = None;
        self.integral = 0.0;
    }

    /// The direction `(linear, angular)` on the unit circle for this grid, or `None` if the line
    /// is not visible. Positive angular turns left, so a line to the right gives a negative one.
    pub fn steer(&mut self, grid: &Grid, now: Instant) -> Option<(f32, f32)> {
        let e = self.offset(grid)?;
        let (de, dt) = match self.previous {
            Some((pe, pt)) if now > pt => {
                let dt = now.seconds_since(pt);
                ((e - pe) / dt, dt)
            }
            _ => (0.0, 0.0),
        };
        self.integral = (self.integral + e * dt).clamp(-1.0, 1.0);
        self.previous = Some((e, now));
        let turn = -(self.kp * e + self.ki * self.integral + self.kd * de).clamp(-1.0, 1.0);
        let linear = (1.0 - self.slow_down * e.abs()).max(self.min_linear);
        let n = super::law::sqrt(linear * linear + turn * turn);
        Some((linear / n, turn / n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn column(x: usize) -> Grid {
        let mut g = Grid::new(32, 32);
        for y in 0..32 {
            g.set_bit(y * 32 + x, true);
        }
        g
    }

    #[test]
    fn turns_towards_the_line_and_slows_in_curves() {
        let mut b = Baseline::default();
        let (l, a) = b.steer(&column(28), Instant(0)).unwrap();
        assert!(
            a < 0.0 && l > 0.0,
            "line on the right: turn right ({l}, {a})"
        );
        assert!(((l * l + a * a) - 1.0).abs() < 1e-3);
        let mut b = Baseline::default();
        let (l2, a2) = b.steer(&column(3), Instant(0)).unwrap();
        assert!(a2 > 0.0, "line on the left: turn left");
        let mut b = Baseline::default();
        let (l3, a3) = b.steer(&column(16), Instant(0)).unwrap();
        assert!(
            a3.abs() < 0.1 && l3 > l2.max(l),
            "centred: straight and faster"
        );
        assert!(
            Baseline::default()
                .steer(&Grid::new(32, 32), Instant(0))
                .is_none()
        );
    }

    #[test]
    fn a_separate_blob_does_not_pull_the_estimate() {
        let mut g = column(16);
        for y in 20..32 {
            for x in 26..32 {
                g.set_bit(y * 32 + x, true);
            }
        }
        let e = Baseline::default().offset(&g).unwrap();
        assert!(e.abs() < 0.05, "offset {e} pulled by the blob");
    }
}
