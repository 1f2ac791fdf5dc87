//! Closed tracks on the floor, as dense polylines with arc length.

use std::f32::consts::TAU;

/// A closed track: points every ~1 cm along the tape's centre line, in metres.
#[derive(Clone, Debug)]
pub struct Track {
    points: Vec<(f32, f32)>,
    /// Cumulative arc length at each point.
    arc: Vec<f32>,
    length: f32,
}

impl Track {
    fn from_curve(n: usize, f: impl Fn(f32) -> (f32, f32)) -> Track {
        Track::from_points((0..n).map(|i| f(i as f32 / n as f32 * TAU)).collect())
    }

    fn from_points(raw: Vec<(f32, f32)>) -> Track {
        let n = raw.len();
        let mut arc = Vec::with_capacity(n);
        let mut s = 0.0;
        for i in 0..n {
            arc.push(s);
            let (a, b) = (raw[i], raw[(i + 1) % n]);
            s += ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        }
        Track {
            points: raw,
            arc,
            length: s,
        }
    }

    /// A stadium-like oval, `a` by `b` metres half-axes (superellipse, so straights and curves).
    pub fn oval(a: f32, b: f32) -> Track {
        Track::from_curve(2000, |t| {
            let (c, s) = (t.cos(), t.sin());
            (
                a * c.signum() * c.abs().powf(0.6),
                b * s.signum() * s.abs().powf(0.6),
            )
        })
    }

    /// A figure eight (lemniscate of Gerono), `a` metres across each loop.
    pub fn figure8(a: f32) -> Track {
        Track::from_curve(3000, |t| (a * t.sin(), a * t.sin() * t.cos()))
    }

    /// A closed loop whose sides wiggle: S-curves in alternating directions.
    pub fn s_curve(r: f32) -> Track {
        Track::from_curve(3000, |t| {
            let rr = r * (1.0 + 0.18 * (3.0 * t).sin());
            (rr * t.cos(), 0.8 * rr * t.sin())
        })
    }

    /// A random smooth closed track from `seed`: a circle of radius ~`r` with a few random
    /// Fourier terms, kept gentle enough that curvature stays moderate.
    pub fn random(seed: u64, r: f32) -> Track {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
            | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f32 / (1u64 << 53) as f32
        };
        let terms: Vec<(f32, f32, f32)> = (2..=4)
            .map(|k| (k as f32, 0.12 / k as f32 * (0.5 + rnd()), rnd() * TAU))
            .collect();
        let squash = 0.7 + 0.3 * rnd();
        Track::from_curve(3000, move |t| {
            let rr = r
                * (1.0
                    + terms
                        .iter()
                        .map(|&(k, amp, ph)| amp * (k * t + ph).sin())
                        .sum::<f32>());
            (rr * t.cos(), squash * rr * t.sin())
        })
    }

    /// A hard random track from `seed`: a closed polygon of 7–9 corners around the origin,
    /// each corner rounded by an arc of radius 0.3–0.9 m, with
    ///
    /// - one hairpin: a spike corner turning 152–160° on a 0.3 m arc (0.8 m of track);
    /// - S-chicanes wherever a corner turns the other way from its neighbours (some corners
    ///   lie inward of them);
    /// - straights of up to 3 m between the arcs.
    ///
    /// The radius is never below [`HARD_MIN_RADIUS`]; parts of the track more than 1.5 m apart
    /// along it stay at least 0.45 m apart, so the camera sees one line at a time except at
    /// the hairpin. Draws are retried from the seed's own stream until all that holds. The
    /// track starts in the middle of its longest straight.
    pub fn hard(seed: u64) -> Track {
        let mut rnd = xorshift(seed ^ 0x4A2D_0000);
        for _ in 0..10_000 {
            if let Some(t) = hard_attempt(&mut rnd) {
                return t;
            }
        }
        // Not reached for any seed tried (0..10_000); a plain rounded square if it were.
        Track::oval(1.6, 1.6)
    }

    /// The smallest turn radius along the track (m): the circumradius of points 5 cm apart on
    /// either side of each point.
    pub fn min_radius(&self) -> f32 {
        let n = self.points.len();
        let k = ((0.05 / (self.length / n as f32)).round() as usize).max(1);
        (0..n)
            .map(|i| {
                let (a, b, c) = (
                    self.points[(i + n - k) % n],
                    self.points[i],
                    self.points[(i + k) % n],
                );
                circumradius(a, b, c)
            })
            .fold(f32::MAX, f32::min)
    }

    /// The largest change of heading (degrees) within any `window` metres of track.
    pub fn sharpest_turn(&self, window: f32) -> f32 {
        let n = self.points.len();
        let step = self.length / n as f32;
        let k = ((window / step).round() as usize).clamp(2, n / 2);
        let heading = |i: usize| {
            let (a, b) = (self.points[i % n], self.points[(i + 1) % n]);
            (b.1 - a.1).atan2(b.0 - a.0)
        };
        // Accumulate signed turning so that turns past 180° are measured whole.
        let turn: Vec<f32> = (0..n).map(|i| wrap(heading(i + 1) - heading(i))).collect();
        let mut best = 0f32;
        let mut sum: f32 = turn[..k].iter().sum();
        for i in 0..n {
            best = best.max(sum.abs());
            sum += turn[(i + k) % n] - turn[i];
        }
        best.to_degrees()
    }

    /// The longest stretch (m) whose heading changes by less than 1° per 10 cm.
    pub fn longest_straight(&self) -> f32 {
        let n = self.points.len();
        let step = self.length / n as f32;
        let k = ((0.1 / step).round() as usize).max(1);
        let straight = |i: usize| {
            let (a, b, c) = (
                self.points[i % n],
                self.points[(i + k) % n],
                self.points[(i + 2 * k) % n],
            );
            let h1 = (b.1 - a.1).atan2(b.0 - a.0);
            let h2 = (c.1 - b.1).atan2(c.0 - b.0);
            wrap(h2 - h1).abs() < 1f32.to_radians()
        };
        let (mut best, mut run) = (0usize, 0usize);
        for i in 0..2 * n {
            if straight(i) {
                run += 1;
                best = best.max(run.min(n));
            } else {
                run = 0;
            }
        }
        (best + 2 * k) as f32 * step
    }

    /// Centre-line points.
    pub fn points(&self) -> &[(f32, f32)] {
        &self.points
    }

    /// Total length (m).
    pub fn length(&self) -> f32 {
        self.length
    }

    /// Index of the nearest centre-line point to `p`, and the distance to it.
    pub fn nearest(&self, p: (f32, f32)) -> (usize, f32) {
        let mut best = (0, f32::MAX);
        for (i, q) in self.points.iter().enumerate() {
            let d = (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2);
            if d < best.1 {
                best = (i, d);
            }
        }
        (best.0, best.1.sqrt())
    }

    /// Like [`nearest`](Track::nearest) but only within `window` points of `hint`, so that
    /// progress follows the robot through the crossing of a figure eight.
    pub fn nearest_near(&self, p: (f32, f32), hint: usize, window: usize) -> (usize, f32) {
        let n = self.points.len();
        let mut best = (hint % n, f32::MAX);
        for k in 0..=2 * window {
            let i = (hint + n + k - window.min(n)) % n;
            let q = self.points[i];
            let d = (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2);
            if d < best.1 {
                best = (i, d);
            }
        }
        (best.0, best.1.sqrt())
    }

    /// The curvature (1/m, unsigned) at every point: the inverse circumradius of the points
    /// 5 cm before and after it.
    pub fn curvatures(&self) -> Vec<f32> {
        let n = self.points.len();
        let k = ((0.05 / (self.length / n as f32)).round() as usize).max(1);
        (0..n)
            .map(|i| {
                let r = circumradius(
                    self.points[(i + n - k) % n],
                    self.points[i],
                    self.points[(i + k) % n],
                );
                if r == f32::MAX { 0.0 } else { 1.0 / r }
            })
            .collect()
    }

    /// The index of the point `ds` metres ahead of point `i` along the track.
    pub fn index_ahead(&self, i: usize, ds: f32) -> usize {
        let n = self.points.len();
        let target = self.arc(i) + ds;
        let mut j = i % n;
        for _ in 0..n {
            let next = (j + 1) % n;
            let mut a = self.arc(next);
            if next <= i % n {
                a += self.length;
            }
            if a > target {
                return j;
            }
            j = next;
        }
        j
    }

    /// Arc length at point `i`.
    pub fn arc(&self, i: usize) -> f32 {
        self.arc[i % self.arc.len()]
    }

    /// The point `ds` metres ahead of point `i` along the track.
    pub fn ahead(&self, i: usize, ds: f32) -> (f32, f32) {
        let n = self.points.len();
        let mut j = i;
        let mut s = 0.0;
        while s < ds {
            let (a, b) = (self.points[j % n], self.points[(j + 1) % n]);
            s += ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
            j += 1;
        }
        self.points[j % n]
    }

    /// A start pose on the track: position of point 0 and the heading along the track.
    pub fn start(&self) -> (f32, f32, f32) {
        let (a, b) = (self.points[0], self.points[5]);
        (a.0, a.1, (b.1 - a.1).atan2(b.0 - a.0))
    }

    /// Bounding box (min x, min y, max x, max y).
    pub fn bounds(&self) -> (f32, f32, f32, f32) {
        self.points
            .iter()
            .fold((f32::MAX, f32::MAX, f32::MIN, f32::MIN), |b, p| {
                (b.0.min(p.0), b.1.min(p.1), b.2.max(p.0), b.3.max(p.1))
            })
    }
}

/// The smallest turn radius of every track `hard:SEED` (m).
pub const HARD_MIN_RADIUS: f32 = 0.3;

fn xorshift(seed: u64) -> impl FnMut() -> f32 {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407)
        | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    }
}

fn wrap(a: f32) -> f32 {
    let mut a = a;
    while a > std::f32::consts::PI {
        a -= TAU;
    }
    while a < -std::f32::consts::PI {
        a += TAU;
    }
    a
}

fn circumradius(a: (f32, f32), b: (f32, f32), c: (f32, f32)) -> f32 {
    let d = |p: (f32, f32), q: (f32, f32)| ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt();
    let cross = ((b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)).abs();
    if cross < 1e-9 {
        f32::MAX
    } else {
        d(a, b) * d(b, c) * d(c, a) / (2.0 * cross)
    }
}

/// One try at [`Track::hard`]: `None` when the draw breaks a rule.
fn hard_attempt(rnd: &mut impl FnMut() -> f32) -> Option<Track> {
    let n = 7 + (rnd() * 3.0) as usize % 3;
    let base = TAU / n as f32;
    let mut corners: Vec<(f32, f32)> = Vec::with_capacity(n + 2);
    // The spike: a far corner between two near ones, close in angle.
    let spike_r = 3.2 + 0.4 * rnd();
    let (side_r, side_a) = (1.0 + 0.2 * rnd(), 0.30 + 0.12 * rnd());
    corners.push((side_r * (-side_a).cos(), side_r * (-side_a).sin()));
    corners.push((spike_r, 0.0));
    corners.push((side_r * side_a.cos(), side_r * side_a.sin()));
    // The rest: corners at jittered angles, some pulled inward (chicanes).
    let start = side_a + 0.6 * base;
    let span = TAU - 2.0 * side_a - 1.2 * base;
    let others = n - 3;
    for k in 0..others {
        let a = start + span * (k as f32 + 0.2 + 0.6 * rnd()) / others as f32;
        let r = if rnd() < 0.3 {
            0.9 + 0.3 * rnd()
        } else {
            1.5 + 0.7 * rnd()
        };
        corners.push((r * a.cos(), r * a.sin()));
    }
    // Round each corner with an arc: the tangent points at distance t = r tan(|turn| / 2).
    let m = corners.len();
    let mut turns = Vec::with_capacity(m);
    for i in 0..m {
        let (p, c, q) = (corners[(i + m - 1) % m], corners[i], corners[(i + 1) % m]);
        let h_in = (c.1 - p.1).atan2(c.0 - p.0);
        let h_out = (q.1 - c.1).atan2(q.0 - c.0);
        turns.push(wrap(h_out - h_in));
    }
    let spike = turns[1].abs().to_degrees();
    if !(152.0..=160.0).contains(&spike) {
        return None;
    }
    let mut radius: Vec<f32> = (0..m)
        .map(|i| {
            if i == 1 {
                HARD_MIN_RADIUS
            } else {
                0.3 + 0.6 * rnd()
            }
        })
        .collect();
    let tangent = |r: f32, turn: f32| r * (turn.abs() / 2.0).tan();
    for i in 0..m {
        let j = (i + 1) % m;
        let (c, q) = (corners[i], corners[j]);
        let len = ((q.0 - c.0).powi(2) + (q.1 - c.1).powi(2)).sqrt();
        for _ in 0..20 {
            if tangent(radius[i], turns[i]) + tangent(radius[j], turns[j]) <= len - 0.05 {
                break;
            }
            for k in [i, j] {
                radius[k] = (radius[k] * 0.85).max(HARD_MIN_RADIUS);
            }
        }
        let straight = len - tangent(radius[i], turns[i]) - tangent(radius[j], turns[j]);
        // The hairpin's legs are straight for at least 0.2 m, so that no other turn falls
        // within a metre of its apex.
        let shortest = if i <= 1 { 0.2 } else { 0.05 };
        if !(shortest..=3.0).contains(&straight) {
            return None;
        }
    }
    // Walk: for each corner, its arc, then the straight to the next corner's arc.
    let mut pts: Vec<(f32, f32)> = Vec::new();
    let mut apex = 0;
    // The longest straight: index of its first point and its points.
    let mut longest = (0, 0);
    for i in 0..m {
        let (p, c) = (corners[(i + m - 1) % m], corners[i]);
        let h_in = (c.1 - p.1).atan2(c.0 - p.0);
        let t = tangent(radius[i], turns[i]);
        let a = (c.0 - t * h_in.cos(), c.1 - t * h_in.sin());
        // The arc's centre is to the left for a left turn.
        let s = turns[i].signum();
        let centre = (
            a.0 - s * radius[i] * h_in.sin(),
            a.1 + s * radius[i] * h_in.cos(),
        );
        let steps = ((radius[i] * turns[i].abs()) / 0.01).ceil().max(1.0) as usize;
        if i == 1 {
            apex = pts.len() + steps / 2;
        }
        for k in 0..steps {
            let h = h_in + turns[i] * k as f32 / steps as f32;
            pts.push((
                centre.0 + s * radius[i] * h.sin(),
                centre.1 - s * radius[i] * h.cos(),
            ));
        }
        let h_out = h_in + turns[i];
        let b = (c.0 + t * h_out.cos(), c.1 + t * h_out.sin());
        let q = corners[(i + 1) % m];
        let t_next = tangent(radius[(i + 1) % m], turns[(i + 1) % m]);
        let len = ((q.0 - c.0).powi(2) + (q.1 - c.1).powi(2)).sqrt() - t - t_next;
        let steps = (len / 0.01).ceil().max(1.0) as usize;
        if steps > longest.1 {
            longest = (pts.len(), steps);
        }
        for k in 0..steps {
            let f = k as f32 / steps as f32 * len;
            pts.push((b.0 + f * h_out.cos(), b.1 + f * h_out.sin()));
        }
    }
    // Start in the middle of the longest straight, so that every controller starts on the
    // line and facing along it (from a corner's arc, the line may be out of view).
    let first = longest.0 + longest.1 / 2;
    pts.rotate_left(first);
    apex = (apex + pts.len() - first) % pts.len();
    let track = Track::from_points(pts);
    // Parts far apart along the track stay apart on the floor, except the hairpin's legs
    // (within 2 m of its apex).
    let far = 1.5;
    let along = |i: usize, j: usize| {
        let d = (track.arc[j] - track.arc[i]).abs();
        d.min(track.length - d)
    };
    let coarse: Vec<usize> = (0..track.points.len()).step_by(5).collect();
    for (x, &i) in coarse.iter().enumerate() {
        for &j in &coarse[x + 1..] {
            if along(i, j) < far || (along(i, apex) < 2.0 && along(j, apex) < 2.0) {
                continue;
            }
            let (p, q) = (track.points[i], track.points[j]);
            if (p.0 - q.0).powi(2) + (p.1 - q.1).powi(2) < 0.45 * 0.45 {
                return None;
            }
        }
    }
    Some(track)
}
