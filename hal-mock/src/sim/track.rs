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
        let raw: Vec<(f32, f32)> = (0..n).map(|i| f(i as f32 / n as f32 * TAU)).collect();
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
