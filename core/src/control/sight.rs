//! Is there a line in this grid? "Some cell set" is not enough: a vignetted lens, a dark floor
//! patch or an object of the tape's hue also set cells, and a guide that took them for a line
//! would steer at it instead of entering "line lost".
//!
//! [`LineRule::track`] calls the line seen when the grid is not too full and at least one
//! 8-connected group of set cells looks like a piece of tape: large enough, and either
//! elongated (the ratio of the axes of its second moments) or sparse in its bounding box (a
//! curve or a crossing, whose cells spread over a large box). Blobs — a lens corner, a floor
//! patch, a box — are compact on both counts. It keeps only the line for the network. The defaults come from simulated and real frames
//! with and without tape (`docs/line-rule.md`).

use micromath::F32Ext;

use crate::preprocess::{Grid, MAX_GRID_SIDE};

/// The thresholds of the "line seen" decision; in `robot.json` as `"line": {...}`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[serde(default)]
#[non_exhaustive]
pub struct LineRule {
    /// More than this fraction of the cells set is not a line (0..=1; 1 turns the test off).
    pub max_fill: f32,
    /// Fewest cells in a group that can be a line.
    pub min_cells: u16,
    /// A group whose long axis is at least this many times its short axis is line-shaped
    /// (when no group is a clear piece of line, the largest such group is the line) ...
    pub min_elongation: f32,
    /// ... or whose cells fill at most this fraction of `w² + h²` of its bounding box.
    pub max_density: f32,
    /// A group this elongated is clearly a piece of line; all such groups are kept ...
    pub keep_elongation: f32,
    /// ... or this sparse.
    pub keep_density: f32,
    /// Memory of the line, while following: if some group lies within this many cells (rows
    /// and columns) of the line kept in the previous frame, groups farther away are ignored;
    /// if none does (the line jumped past a gap or an occluder), the rule decides as it would
    /// without memory. An object of the tape's hue beside the line is then not taken for it
    /// while the line itself is in view. 0 turns the memory off.
    pub follow_cells: u8,
}

impl Default for LineRule {
    fn default() -> LineRule {
        LineRule {
            max_fill: 0.45,
            min_cells: 8,
            min_elongation: 1.5,
            max_density: 0.3,
            keep_elongation: 2.0,
            keep_density: 0.2,
            follow_cells: 4,
        }
    }
}

/// What [`LineRule::judge`] decided about one grid.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Sight {
    /// A group of cells shaped like a line.
    Seen,
    /// No cell set.
    Empty,
    /// Too many cells set (percent of the grid).
    TooFull {
        /// Cells set, percent.
        percent: u8,
    },
    /// No group of cells has the size and shape of a line.
    NoLineShape {
        /// Cells in the largest group.
        largest: u16,
        /// Groups found.
        groups: u16,
    },
    /// The line left the view by a side edge, and what passes for a line now lies neither at
    /// that edge nor near the line last kept ([`LineTracker`]).
    AwayFromExit {
        /// The edge the line left by.
        edge: Edge,
    },
}

/// A side edge of the view.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Edge {
    /// Column 0.
    Left,
    /// The last column.
    Right,
}

impl Edge {
    /// The edge `grid`'s cells touch, if they touch exactly one of the two.
    fn touched_by(grid: &Grid) -> Option<Edge> {
        match (
            grid_touches(grid, Edge::Left),
            grid_touches(grid, Edge::Right),
        ) {
            (true, false) => Some(Edge::Left),
            (false, true) => Some(Edge::Right),
            _ => None,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Edge::Left => "left",
            Edge::Right => "right",
        }
    }
}

/// Whether some set cell of `grid` lies in the column of `edge`.
fn grid_touches(grid: &Grid, edge: Edge) -> bool {
    let column = match edge {
        Edge::Left => 0,
        Edge::Right => grid.width().saturating_sub(1),
    };
    (0..grid.height()).any(|y| grid.get(column, y))
}

impl Sight {
    /// Whether the line is seen.
    pub fn is_seen(self) -> bool {
        self == Sight::Seen
    }
}

impl core::fmt::Display for Sight {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Sight::Seen => f.write_str("line seen"),
            Sight::Empty => f.write_str("no line cells"),
            Sight::TooFull { percent } => {
                write!(f, "grid implausible as a line: {percent} % set")
            }
            Sight::NoLineShape { largest, groups } => write!(
                f,
                "grid implausible as a line: {groups} groups, the largest {largest} cells, none line-shaped"
            ),
            Sight::AwayFromExit { edge } => write!(
                f,
                "the line left the view by the {} edge, and nothing at that edge passes for it",
                edge.name()
            ),
        }
    }
}

/// Shape of one connected group of cells.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Group {
    /// Cells.
    pub cells: u16,
    /// Long axis over short axis of its second moments (1 for a disc or square).
    pub elongation: f32,
    /// `cells / (w² + h²)` of its bounding box.
    pub density: f32,
}

impl LineRule {
    /// Checks every value is finite and in range; the name of the first that is not.
    pub fn validate(&self) -> Result<(), &'static str> {
        if !(self.max_fill.is_finite() && self.max_fill > 0.0 && self.max_fill <= 1.0) {
            return Err("line.max_fill");
        }
        if !(self.min_elongation.is_finite() && self.min_elongation >= 1.0) {
            return Err("line.min_elongation");
        }
        if !(self.max_density.is_finite() && self.max_density >= 0.0) {
            return Err("line.max_density");
        }
        if !(self.keep_elongation.is_finite() && self.keep_elongation >= 1.0) {
            return Err("line.keep_elongation");
        }
        if !(self.keep_density.is_finite() && self.keep_density >= 0.0) {
            return Err("line.keep_density");
        }
        Ok(())
    }

    /// A group of at least `min_cells` that is clearly a piece of line: elongated or sparse
    /// enough to be kept beside others.
    fn is_piece(&self, group: &Group) -> bool {
        group.cells >= self.min_cells
            && (group.elongation >= self.keep_elongation || group.density <= self.keep_density)
    }

    /// A group of at least `min_cells` shaped like a line, if a fat one: a wide tape, or one
    /// close to the camera.
    fn is_line_shaped(&self, group: &Group) -> bool {
        group.cells >= self.min_cells
            && (group.elongation >= self.min_elongation || group.density <= self.max_density)
    }

    /// Whether `grid` shows a line, for a guide that is not following one.
    pub fn judge(&self, grid: &Grid) -> Sight {
        self.track(grid, false).0
    }

    /// Decides whether `grid` shows a line and returns the grid with only the line, in one
    /// pass over its groups:
    ///
    /// 1. more than `max_fill` of the cells set: not a line;
    /// 2. the groups that are clearly pieces of line ([`LineRule::keep_elongation`]), which
    ///    includes the tape beyond an occluder or a gap, are the line;
    /// 3. failing that, the largest line-shaped group ([`LineRule::min_elongation`]);
    /// 4. failing that, and only while `following`: the largest group of at least half
    ///    `min_cells`. A line slipping towards the edge of the view shrinks to a short stub,
    ///    which must not count as lost; a new line (starting, or after a loss) must pass 2–3.
    ///
    /// Blobs beside the line (a lens corner, an object of the tape's hue) are cleared, so the
    /// network steers by the line alone. Unless the line is seen, the grid is returned as it
    /// was.
    pub fn track(&self, grid: &Grid, following: bool) -> (Sight, Grid) {
        self.track_from(grid, following, None)
    }

    /// [`LineRule::track`] with the line kept from the previous frame, for
    /// [`LineRule::follow_cells`]: while `following`, groups near `previous` are preferred.
    pub fn track_from(
        &self,
        grid: &Grid,
        following: bool,
        previous: Option<&Grid>,
    ) -> (Sight, Grid) {
        let ones = grid.count_ones() as usize;
        if ones == 0 {
            return (Sight::Empty, *grid);
        }
        let fill = ones as f32 / grid.len() as f32;
        if fill > self.max_fill {
            let percent = F32Ext::round(100.0 * fill) as u8;
            return (Sight::TooFull { percent }, *grid);
        }
        if let Some(p) = previous
            && following
            && self.follow_cells > 0
            && p.count_ones() > 0
        {
            let near = dilate(p, self.follow_cells as usize);
            let decided = self.decide(grid, following, Some(&near));
            if decided.0.is_seen() {
                return decided;
            }
        }
        self.decide(grid, following, None)
    }

    /// Steps 2–4 of [`LineRule::track`], over the groups that touch `near` (all without it).
    fn decide(
        &self,
        grid: &Grid,
        following: bool,
        near: Option<&[u64; MAX_GRID_SIDE]>,
    ) -> (Sight, Grid) {
        let (w, h) = (grid.width(), grid.height());
        let mut pieces = Grid::new(w, h);
        let (mut shaped, mut shaped_cells) = (Grid::new(w, h), 0);
        let (mut biggest, mut biggest_cells) = (Grid::new(w, h), 0);
        let mut groups = 0u16;
        for_each_group(grid, |g, rows| {
            groups = groups.saturating_add(1);
            if let Some(near) = near
                && !rows.iter().zip(near).any(|(r, n)| r & n != 0)
            {
                return false;
            }
            if self.is_piece(g) {
                set_rows(&mut pieces, rows);
            } else if self.is_line_shaped(g) && g.cells > shaped_cells {
                shaped_cells = g.cells;
                shaped = Grid::new(w, h);
                set_rows(&mut shaped, rows);
            }
            if following && g.cells > biggest_cells {
                biggest = Grid::new(w, h);
                set_rows(&mut biggest, rows);
            }
            biggest_cells = biggest_cells.max(g.cells);
            false
        });
        if pieces.count_ones() > 0 {
            (Sight::Seen, pieces)
        } else if shaped_cells > 0 {
            (Sight::Seen, shaped)
        } else if following && biggest_cells >= self.min_cells.div_ceil(2) {
            (Sight::Seen, biggest)
        } else {
            let sight = Sight::NoLineShape {
                largest: biggest_cells,
                groups,
            };
            (sight, *grid)
        }
    }
}

/// The line rule with its memory: the line kept from the last frame that showed one, which
/// [`LineTracker::track`] passes to [`LineRule::track_from`], and the side edge that line
/// touched (`docs/line-rule.md`, "Where the line left"). The guide reads every grid through
/// one. (`dataset synth` and `dataset dagger` still use [`LineRule::track`] without the
/// memory: a model trained on grids made with it drove worse, `BENCHMARKS.md`.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LineTracker {
    last: Option<Grid>,
    exit: Option<Edge>,
}

impl LineTracker {
    /// A tracker that has seen no line yet.
    pub const fn new() -> LineTracker {
        LineTracker {
            last: None,
            exit: None,
        }
    }

    /// [`LineRule::track_from`] with the line kept last; keeps this frame's line when it
    /// shows one and forgets it when it does not, so after a loss the rule starts afresh.
    ///
    /// Except for one thing it remembers through a loss: when the line kept last touched one
    /// side edge of the view and no other, the line that comes back must touch that edge or
    /// lie near the line kept last (within [`LineRule::follow_cells`]; 0 turns this off with
    /// the rest of the memory). Anything else, a piece of the tape's hue elsewhere, is
    /// [`Sight::AwayFromExit`]. A line slides out by the side it curves to, and the hold and
    /// the search turn the robot that way, so it comes back there.
    /// [`LineTracker::forget_exit`] ends that, for a robot that has stopped.
    pub fn track(&mut self, rule: &LineRule, grid: &Grid, following: bool) -> (Sight, Grid) {
        let (mut sight, mut kept) = rule.track_from(grid, following, self.last.as_ref());
        if let Some(edge) = self.exit
            && rule.follow_cells > 0
            && sight.is_seen()
            && !grid_touches(&kept, edge)
            && !self.near_last(&kept, rule)
        {
            (sight, kept) = (Sight::AwayFromExit { edge }, *grid);
        }
        if sight.is_seen() {
            self.exit = Edge::touched_by(&kept);
        }
        self.last = sight.is_seen().then_some(kept);
        (sight, kept)
    }

    /// Forgets the edge the line left by: after this, a line anywhere in view counts again.
    pub fn forget_exit(&mut self) {
        self.exit = None;
    }

    fn near_last(&self, grid: &Grid, rule: &LineRule) -> bool {
        let Some(last) = &self.last else {
            return false;
        };
        let near = dilate(last, rule.follow_cells as usize);
        bit_rows(grid).iter().zip(&near).any(|(r, n)| r & n != 0)
    }
}

/// The rows of `grid` as bits: bit `x` of entry `y` is cell `(x, y)`.
fn bit_rows(grid: &Grid) -> [u64; MAX_GRID_SIDE] {
    let mut rows = [0u64; MAX_GRID_SIDE];
    for (y, row) in rows.iter_mut().enumerate().take(grid.height()) {
        for x in 0..grid.width() {
            *row |= u64::from(grid.get(x, y)) << x;
        }
    }
    rows
}

/// The rows of `grid` as bits, each set cell grown by `d` cells in every direction.
fn dilate(grid: &Grid, d: usize) -> [u64; MAX_GRID_SIDE] {
    let (w, h) = (grid.width(), grid.height());
    let row_mask = if w == 64 { u64::MAX } else { (1u64 << w) - 1 };
    let rows = bit_rows(grid);
    let mut wide = [0u64; MAX_GRID_SIDE];
    for (out, &r) in wide.iter_mut().zip(&rows).take(h) {
        let mut v = r;
        for k in 1..=d.min(63) {
            v |= r << k | r >> k;
        }
        *out = v & row_mask;
    }
    let mut out = [0u64; MAX_GRID_SIDE];
    for (y, o) in out.iter_mut().enumerate().take(h) {
        let (lo, hi) = (y.saturating_sub(d), (y + d).min(h - 1));
        *o = wide[lo..=hi].iter().fold(0, |a, &r| a | r);
    }
    out
}

/// Sets the cells of `rows` (one bit row per grid row) in `grid`.
fn set_rows(grid: &mut Grid, rows: &[u64]) {
    let w = grid.width();
    for (y, &row) in rows.iter().enumerate() {
        for x in crate::preprocess::grid::set_bits(row) {
            grid.set_bit(y * w + x, true);
        }
    }
}

/// Calls `f` with each 8-connected group of set cells (its shape, and its cells as one bit
/// row per grid row), top row first, until it returns true; returns whether it did. Needs no
/// allocation: groups grow by row-wise bit dilation.
pub fn for_each_group(grid: &Grid, mut f: impl FnMut(&Group, &[u64]) -> bool) -> bool {
    let (w, h) = (grid.width(), grid.height());
    let row_mask = if w == 64 { u64::MAX } else { (1u64 << w) - 1 };
    let mut rest = bit_rows(grid);
    while let Some(y0) = rest[..h].iter().position(|&r| r != 0) {
        let mut rows = [0u64; MAX_GRID_SIDE];
        rows[y0] = rest[y0] & rest[y0].wrapping_neg();
        let group = &mut rows;
        // Grow until nothing changes; each sweep reaches at least one more row or cell.
        loop {
            let mut changed = false;
            for y in 0..h {
                let mut near = group[y];
                if y > 0 {
                    near |= group[y - 1];
                }
                if y + 1 < h {
                    near |= group[y + 1];
                }
                let grown = (near | (near << 1) | (near >> 1)) & row_mask & rest[y];
                if grown != group[y] {
                    group[y] = grown;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) =
            (0f32, 0f32, 0f32, 0f32, 0f32, 0f32);
        let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (w, 0, h, 0);
        for y in 0..h {
            rest[y] &= !group[y];
            let mut bits = group[y];
            if bits != 0 {
                y_lo = y_lo.min(y);
                y_hi = y;
                x_lo = x_lo.min(bits.trailing_zeros() as usize);
                x_hi = x_hi.max(63 - bits.leading_zeros() as usize);
            }
            while bits != 0 {
                let x = bits.trailing_zeros() as f32;
                bits &= bits - 1;
                let yf = y as f32;
                n += 1.0;
                sx += x;
                sy += yf;
                sxx += x * x;
                syy += yf * yf;
                sxy += x * yf;
            }
        }
        // Second moments about the centre, plus a cell's own extent (1/12) so that a line one
        // cell wide has a finite elongation.
        let (mx, my) = (sx / n, sy / n);
        let a = sxx / n - mx * mx + 1.0 / 12.0;
        let c = syy / n - my * my + 1.0 / 12.0;
        let b = sxy / n - mx * my;
        let half = 0.5 * (a + c);
        let d = F32Ext::sqrt(0.25 * (a - c) * (a - c) + b * b);
        let elongation = F32Ext::sqrt((half + d) / (half - d).max(1e-6));
        let (bw, bh) = ((x_hi + 1 - x_lo) as f32, (y_hi + 1 - y_lo) as f32);
        let group = Group {
            cells: n as u16,
            elongation,
            density: n / (bw * bw + bh * bh),
        };
        if f(&group, &rows[..h]) {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: &[&str]) -> Grid {
        let mut g = Grid::new(rows[0].len(), rows.len());
        for (y, r) in rows.iter().enumerate() {
            for (x, c) in r.bytes().enumerate() {
                g.set_bit(y * rows[0].len() + x, c == b'#');
            }
        }
        g
    }

    fn groups(g: &Grid) -> heapless::Vec<Group, 16> {
        let mut v = heapless::Vec::new();
        for_each_group(g, |grp, _| {
            let _ = v.push(*grp);
            false
        });
        v
    }

    #[test]
    fn groups_are_8_connected_and_measured() {
        let g = grid(&[
            "#.......", //
            ".#....##", //
            "..#...##", //
            "........", //
            "...#....",
        ]);
        let v = groups(&g);
        assert_eq!(
            v.iter().map(|g| g.cells).collect::<heapless::Vec<u16, 4>>(),
            [3, 4, 1]
        );
        // A diagonal of three cells: elongated; a 2x2 square: not at all.
        assert!(v[0].elongation > 3.0, "{:?}", v[0]);
        assert!((v[1].elongation - 1.0).abs() < 1e-4, "{:?}", v[1]);
        assert!((v[1].density - 4.0 / 8.0).abs() < 1e-6);
    }

    #[test]
    fn a_line_is_seen_and_blobs_and_floods_are_not() {
        let rule = LineRule::default();
        let mut line = Grid::new(32, 32);
        let mut blob = Grid::new(32, 32);
        let mut flood = Grid::new(32, 32);
        for y in 0..32 {
            for x in 0..32 {
                let i = y * 32 + x;
                // A tape two or three cells wide, leaning right towards the top.
                line.set_bit(i, (14 + (31 - y) / 4..17 + (31 - y) / 4).contains(&x));
                // A lens corner: a quarter disc of radius 10.
                blob.set_bit(i, x * x + y * y < 100);
                flood.set_bit(i, (x + y) % 2 == 0);
            }
        }
        assert_eq!(rule.judge(&line), Sight::Seen);
        assert!(
            matches!(rule.judge(&blob), Sight::NoLineShape { groups: 1, .. }),
            "{}",
            rule.judge(&blob)
        );
        assert_eq!(rule.judge(&flood), Sight::TooFull { percent: 50 });
        assert_eq!(rule.judge(&Grid::new(32, 32)), Sight::Empty);
        // The blob beside the line does not hide it.
        let mut both = line;
        for i in 0..1024 {
            if blob.bit(i) {
                both.set_bit(i, true);
            }
        }
        assert_eq!(rule.judge(&both), Sight::Seen);
        // Filtering keeps the line and clears the blob.
        assert_eq!(rule.track(&both, false), (Sight::Seen, line));
        assert_eq!(rule.track(&blob, false).1, blob);
    }

    #[test]
    fn a_u_turn_is_sparse_enough_to_be_a_line() {
        // A hairpin: two legs joined at the top, three cells wide each.
        let mut g = Grid::new(32, 32);
        for y in 8..32 {
            for x in (8..11).chain(20..23) {
                g.set_bit(y * 32 + x, true);
            }
        }
        for y in 5..8 {
            for x in 8..23 {
                g.set_bit(y * 32 + x, true);
            }
        }
        let v = groups(&g);
        assert_eq!(v.len(), 1);
        assert!(v[0].elongation < 2.0 && v[0].density < 0.3, "{:?}", v[0]);
        assert_eq!(LineRule::default().judge(&g), Sight::Seen);
    }

    #[test]
    fn a_stub_keeps_a_followed_line_but_does_not_start_one() {
        // A 3x2 stub at the edge of the view beside a lone cell.
        let g = grid(&[
            "........", //
            "#.......", //
            "......##", //
            "......##", //
            "......##",
        ]);
        let rule = LineRule::default();
        assert!(matches!(
            rule.track(&g, false).0,
            Sight::NoLineShape { largest: 6, .. }
        ));
        assert_eq!(rule.judge(&g), rule.track(&g, false).0);
        let (sight, kept) = rule.track(&g, true);
        assert_eq!(sight, Sight::Seen);
        // Only the stub is kept.
        assert_eq!(kept.count_ones(), 6);
        assert!(!kept.get(0, 1) && kept.get(7, 4));
        // Too small even for a stub: lost.
        let dot = grid(&["#...", "...."]);
        assert!(!rule.track(&dot, true).0.is_seen());
    }

    /// Bars `x0..x1` by `y0..y1` of set cells on a 32x32 grid.
    fn bars(bars: &[(usize, usize, usize, usize)]) -> Grid {
        let mut g = Grid::new(32, 32);
        for &(x0, x1, y0, y1) in bars {
            for y in y0..y1 {
                for x in x0..x1 {
                    g.set_bit(y * 32 + x, true);
                }
            }
        }
        g
    }

    #[test]
    fn the_memory_keeps_the_followed_line_and_drops_a_far_piece_of_its_hue() {
        let rule = LineRule::default();
        assert_eq!(rule.follow_cells, 4);
        let line = bars(&[(8, 11, 10, 32)]);
        let decoy = bars(&[(24, 26, 0, 13)]);
        let both = bars(&[(8, 11, 10, 32), (24, 26, 0, 13)]);
        // Both are clear pieces of line without memory, so both are kept.
        assert_eq!(rule.track(&both, true), (Sight::Seen, both));
        // The line was two columns to the right a frame ago: only it is kept now.
        let before = bars(&[(10, 13, 12, 32)]);
        assert_eq!(
            rule.track_from(&both, true, Some(&before)),
            (Sight::Seen, line)
        );
        // Four cells away still counts; five do not, and then nothing is near, so the rule
        // decides as without memory.
        let four = bars(&[(14, 15, 20, 32)]);
        assert_eq!(rule.track_from(&both, true, Some(&four)).1, line);
        let far = bars(&[(15, 16, 20, 32)]);
        assert_eq!(
            rule.track_from(&both, true, Some(&far)),
            (Sight::Seen, both)
        );
        // Near the other piece: that one is followed.
        let right = bars(&[(27, 28, 0, 10)]);
        assert_eq!(rule.track_from(&both, true, Some(&right)).1, decoy);
        // No memory when not following, nor with `follow_cells` 0.
        assert_eq!(rule.track_from(&both, false, Some(&before)).1, both);
        let off = LineRule {
            follow_cells: 0,
            ..rule
        };
        assert_eq!(off.track_from(&both, true, Some(&before)).1, both);
    }

    /// `figure8` among clutter at 1.0 m/s (`docs/line-rule.md`, "Where the line left"): the
    /// line slides out by the left edge while a disc of the tape's hue sits in view. The rule
    /// alone takes the disc for the line; the tracker holds out for the left edge.
    #[test]
    fn a_line_that_left_by_a_side_comes_back_there_and_not_as_a_disc_elsewhere() {
        let rule = LineRule::default();
        // The line, two cells wide, from the bottom towards the left edge; the disc, 5x3.
        let line = |x0: usize| {
            let mut g = Grid::new(32, 32);
            for y in 20..32 {
                let x = x0.saturating_sub((31 - y) / 2);
                for dx in 0..2 {
                    g.set_bit(y * 32 + (x + dx).min(31), true);
                }
            }
            g
        };
        let disc = bars(&[(18, 23, 4, 7)]);
        let with = |a: &Grid, b: &Grid| {
            let mut g = *a;
            for i in 0..a.len() {
                g.set_bit(i, a.bit(i) || b.bit(i));
            }
            g
        };
        let leaving = line(4);
        assert_eq!(Edge::touched_by(&leaving), Some(Edge::Left));
        let mut t = LineTracker::new();
        assert_eq!(t.track(&rule, &with(&leaving, &disc), true).1, leaving);
        // The line is gone. Without the tracker the disc passes (it is line-shaped), with it
        // not, nor in the hold that follows (not following).
        assert!(rule.track(&disc, false).0.is_seen());
        assert!(rule.track_from(&disc, true, Some(&leaving)).0.is_seen());
        let away = Sight::AwayFromExit { edge: Edge::Left };
        assert_eq!(t.track(&rule, &disc, true), (away, disc));
        assert_eq!(t.track(&rule, &disc, false).0, away);
        // The line comes back by the left edge: it is the line again, the disc is cleared.
        let back = line(2);
        assert_eq!(
            t.track(&rule, &with(&back, &disc), false),
            (Sight::Seen, back)
        );
        // A robot that stopped takes what it finds.
        assert_eq!(t.track(&rule, &disc, true).0, away);
        t.forget_exit();
        assert_eq!(t.track(&rule, &disc, false), (Sight::Seen, disc));
        // A line that touched no side edge (it ended at a gap in the tape) sets nothing: the
        // next piece may be anywhere.
        let mut t = LineTracker::new();
        let ending = bars(&[(15, 17, 20, 32)]);
        assert_eq!(Edge::touched_by(&ending), None);
        assert!(t.track(&rule, &ending, true).0.is_seen());
        assert!(t.track(&rule, &disc, true).0.is_seen());
        assert_eq!(
            away.to_string(),
            "the line left the view by the left edge, and nothing at that edge passes for it"
        );
    }

    #[test]
    fn full_width_rows_and_bad_settings() {
        let mut g = Grid::new(64, 2);
        for i in 0..64 {
            g.set_bit(i, true);
        }
        let v = groups(&g);
        assert_eq!((v.len(), v[0].cells), (1, 64));
        let bad = LineRule {
            max_fill: 0.0,
            ..LineRule::default()
        };
        assert_eq!(bad.validate(), Err("line.max_fill"));
        assert_eq!(LineRule::default().validate(), Ok(()));
    }
}
