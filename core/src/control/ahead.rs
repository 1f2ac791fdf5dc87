//! Slowing for the curve ahead (`docs/hard-worlds.md`, "Slowing for what the camera sees").
//!
//! A steering direction says how sharply to turn *now*; it cannot say that a hairpin is coming
//! while the robot still drives straight. The grid can: the line is traced from the nearest row
//! upwards, and the further it bends away from where it starts, or the sooner it leaves the
//! view at a side, the slower the robot drives. Only the speed changes: both wheels are scaled
//! together, so the curvature the steering asked for is kept.

use crate::preprocess::Grid;

/// Cells the traced line may move between neighbouring rows before the trace stops (a jump
/// that far is another object, not the line).
const MAX_STEP: f32 = 3.0;

/// Rows without a set cell the trace may cross (a gap in the tape, an occluder).
const MAX_GAP: usize = 2;

/// How much the line visible in `grid` bends: 0 for a line that runs straight up from where it
/// enters the bottom, towards 1 for a line that moves half the grid's width across, and 1 for a
/// line that leaves the view at a side before the top rows. `None` without a set cell.
///
/// The trace starts at the lowest row with a set cell, at the run of cells nearest the centre,
/// and in each row above follows the run nearest the previous row's; it ends at a jump of more
/// than [`MAX_STEP`] cells or a gap of more than [`MAX_GAP`] rows.
pub fn bend(grid: &Grid) -> Option<f32> {
    let (w, h) = (grid.width(), grid.height());
    if w == 0 || h == 0 {
        return None;
    }
    let half = (w as f32 - 1.0).max(1.0) / 2.0;
    let mut start: Option<f32> = None;
    let mut previous = half;
    let mut gap = 0;
    let mut most = 0.0f32;
    for y in (0..h).rev() {
        let Some((centre, left, right)) = nearest_run(grid, y, previous) else {
            if start.is_some() {
                gap += 1;
                if gap > MAX_GAP {
                    break;
                }
            }
            continue;
        };
        if start.is_some() && (centre - previous).abs() > MAX_STEP {
            break;
        }
        gap = 0;
        let from = *start.get_or_insert(centre);
        most = most.max((centre - from).abs() / half);
        // Leaving at a side edge in the upper two thirds of the grid: the line turns away out
        // of view (at the bottom rows the robot is merely beside it).
        if (left == 0 || right == w - 1) && y < 2 * h / 3 && (centre - from).abs() >= 1.0 {
            return Some(1.0);
        }
        previous = centre;
    }
    start.map(|_| most.min(1.0))
}

/// The run of set cells in row `y` whose centre is nearest `expect`: `(centre, first, last)`.
fn nearest_run(grid: &Grid, y: usize, expect: f32) -> Option<(f32, usize, usize)> {
    let w = grid.width();
    let mut best: Option<(f32, f32, usize, usize)> = None;
    let mut x = 0;
    while x < w {
        if !grid.get(x, y) {
            x += 1;
            continue;
        }
        let first = x;
        while x < w && grid.get(x, y) {
            x += 1;
        }
        let centre = (first + x - 1) as f32 / 2.0;
        let d = (centre - expect).abs();
        if best.is_none_or(|(bd, ..)| d < bd) {
            best = Some((d, centre, first, x - 1));
        }
    }
    best.map(|(_, c, l, r)| (c, l, r))
}

/// The speed factor for a grid whose line bends by `bend`: `v_max` is cut by `gain * bend`
/// of itself, but not below `min_v` (m/s); 1 when `gain` is 0 or `min_v` is at least `v_max`.
pub fn speed_factor(bend: f32, gain: f32, min_v: f32, v_max: f32) -> f32 {
    if !(v_max > min_v && gain > 0.0) {
        return 1.0;
    }
    let v = (v_max * (1.0 - gain * bend.clamp(0.0, 1.0))).max(min_v);
    (v / v_max).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_of(cells: impl Fn(usize, usize) -> bool) -> Grid {
        let mut g = Grid::new(32, 32);
        for y in 0..32 {
            for x in 0..32 {
                g.set_bit(y * 32 + x, cells(x, y));
            }
        }
        g
    }

    #[test]
    fn a_straight_line_does_not_bend() {
        let g = grid_of(|x, _| (15..17).contains(&x));
        assert_eq!(bend(&g), Some(0.0));
        assert_eq!(bend(&Grid::new(32, 32)), None);
    }

    #[test]
    fn a_line_drifting_across_bends_by_its_drift() {
        // From x = 16 at the bottom to x = 16 + 8 at the top: a quarter of the width.
        let g = grid_of(|x, y| x == 16 + (31 - y) / 4);
        let b = bend(&g).unwrap();
        assert!((b - 7.0 / 15.5).abs() < 1e-4, "{b}");
    }

    #[test]
    fn a_line_leaving_at_a_side_bends_fully() {
        // Straight up to row 16, then off to the right edge within a few rows.
        let g = grid_of(|x, y| {
            if y >= 16 {
                x == 16
            } else {
                x == (16 + 2 * (16 - y)).min(31)
            }
        });
        assert_eq!(bend(&g), Some(1.0));
    }

    #[test]
    fn a_separate_blob_is_not_traced() {
        // The line straight up the middle, a blob in the top right corner.
        let g = grid_of(|x, y| (15..17).contains(&x) || (x >= 28 && y < 4));
        assert_eq!(bend(&g), Some(0.0));
    }

    #[test]
    fn the_factor_slows_down_to_the_floor() {
        assert_eq!(speed_factor(0.0, 1.0, 0.35, 1.0), 1.0);
        assert!((speed_factor(0.5, 1.0, 0.35, 1.0) - 0.5).abs() < 1e-6);
        assert!((speed_factor(1.0, 1.0, 0.35, 1.0) - 0.35).abs() < 1e-6);
        // At or below the floor nothing changes; a zero gain turns it off.
        assert_eq!(speed_factor(1.0, 1.0, 0.35, 0.3), 1.0);
        assert_eq!(speed_factor(1.0, 0.0, 0.35, 1.0), 1.0);
    }
}
