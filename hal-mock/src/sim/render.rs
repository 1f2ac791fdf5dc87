//! The camera's view: a top-down floor texture (concrete noise plus the tape) and a pinhole
//! camera on the robot looking down at it, with D415 colour intrinsics.

use super::track::Track;
use strength_reduce::StrengthReducedU64;

/// Texels per metre of the floor texture (5 mm texels).
const TEXELS_PER_M: f32 = 200.0;

/// What the floor is made of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Material {
    /// Grey concrete with noise.
    #[default]
    Concrete,
    /// Wooden planks.
    Wood,
    /// Light tiles with grout lines.
    Tiles,
}

/// Floor material and lighting.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Look {
    /// Material.
    pub material: Material,
    /// Light falls off linearly by this fraction from one side of the floor to the other.
    pub gradient: f32,
    /// Number of shadows.
    pub shadows: usize,
    /// Paint every clutter object in a random colour: no decoys of the tape's hue (by default
    /// a third of them are, see [`Floor::new`]). The placement is unchanged.
    pub no_decoys: bool,
}

/// How the tape is laid along the track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tape {
    /// Fraction of the track's length with no tape, 0..=0.9: the tape is cut into pieces with
    /// gaps 5–20 cm long between them (shorter only when the whole removed length is under
    /// 5 cm), placed from the floor's seed. 0 = unbroken tape.
    pub gaps: f32,
    /// Whether there is tape at all; `false` leaves the floor, clutter and occluders as they
    /// would be (the track still places them) with no tape, for frames that must show no line.
    pub laid: bool,
}

impl Default for Tape {
    fn default() -> Tape {
        Tape {
            gaps: 0.0,
            laid: true,
        }
    }
}

/// Arc-length intervals `(start, end)` (m) of the gaps: `gaps` of `length` removed in pieces
/// 5–20 cm long, `start` in `0..length`, `end` possibly past `length` (the interval wraps).
fn gap_intervals(length: f32, gaps: f32, rnd: &mut impl FnMut() -> f32) -> Vec<(f32, f32)> {
    let removed = gaps.clamp(0.0, 0.9) * length;
    if removed <= 0.0 {
        return Vec::new();
    }
    let (lo, hi) = (0.05f32, 0.20f32);
    let fewest = (removed / hi).ceil().max(1.0);
    let most = (removed / lo).floor().max(fewest);
    let n = (removed / 0.125).round().clamp(fewest, most) as usize;
    // Equal gaps, then random transfers between pairs that keep every gap within 5–20 cm.
    let mut len = vec![removed / n as f32; n];
    for _ in 0..4 * n {
        let (a, b) = (
            (rnd() * n as f32) as usize % n,
            (rnd() * n as f32) as usize % n,
        );
        let room = (len[a] - lo).min(hi - len[b]).max(0.0);
        let d = rnd() * room;
        len[a] -= d;
        len[b] += d;
    }
    // Tape pieces between the gaps, of random relative lengths.
    let weights: Vec<f32> = (0..n).map(|_| 0.5 + rnd()).collect();
    let total: f32 = weights.iter().sum();
    let mut s = rnd() * length;
    let mut out = Vec::with_capacity(n);
    for (g, w) in len.iter().zip(&weights) {
        out.push((s % length, s % length + g));
        s += g + (length - removed) * w / total;
    }
    out
}

/// Whether arc length `s` (m, `0..length`) falls in one of `gaps`.
pub fn in_gap(gaps: &[(f32, f32)], s: f32, length: f32) -> bool {
    gaps.iter()
        .any(|&(a, b)| (s >= a && s < b) || (s + length >= a && s + length < b))
}

/// The floor as a top-down RGB texture.
pub struct Floor {
    origin: (f32, f32),
    width: usize,
    height: usize,
    texels: Vec<[u8; 3]>,
    wall: [u8; 3],
    concrete: [u8; 3],
    /// Ground truth: which texels show tape (after clutter and occluders are painted).
    tape_mask: Vec<bool>,
    /// Arc-length intervals of the track with no tape (see [`Tape::gaps`]).
    gaps: Vec<(f32, f32)>,
}

fn hash(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x
}

impl Floor {
    /// Paints `track` with tape of `tape_width` metres and colour `tape` on noisy concrete,
    /// then `clutter` objects beside the track (a third of them of a hue like the tape's) and
    /// `occlusion` dark objects lying across the tape.
    pub fn new(
        track: &Track,
        tape_width: f32,
        tape: [u8; 3],
        seed: u64,
        clutter: usize,
        occlusion: usize,
    ) -> Floor {
        Floor::with_look(
            track,
            tape_width,
            tape,
            seed,
            clutter,
            occlusion,
            &Look::default(),
            Tape::default(),
        )
    }

    /// [`Floor::new`] with a floor material and lighting (a gradient across the floor and
    /// shadows, both baked into the texture) and the tape's layout: gaps, or no tape at all.
    #[allow(clippy::too_many_arguments)]
    pub fn with_look(
        track: &Track,
        tape_width: f32,
        tape: [u8; 3],
        seed: u64,
        clutter: usize,
        occlusion: usize,
        look: &Look,
        layout: Tape,
    ) -> Floor {
        let (x0, y0, x1, y1) = track.bounds();
        let margin = 2.0;
        let origin = (x0 - margin, y0 - margin);
        let width = ((x1 - x0 + 2.0 * margin) * TEXELS_PER_M) as usize;
        let height = ((y1 - y0 + 2.0 * margin) * TEXELS_PER_M) as usize;
        let concrete = [118, 116, 110];
        let mut texels: Vec<[u8; 3]> = (0..width * height)
            .map(|i| {
                let n = (hash(i as u64 ^ seed) % 25) as i32 - 12;
                let (tx, ty) = (i % width, i / width);
                let base = match look.material {
                    Material::Concrete => concrete,
                    Material::Wood => {
                        // Planks 15 cm wide along x, each its own shade, with a grain.
                        let plank = ty / 30;
                        let shade = (hash(plank as u64 ^ seed) % 40) as i32 - 20;
                        let grain = (((tx as f32) * 0.07 + plank as f32).sin() * 8.0) as i32;
                        let gap = ty % 30 == 0;
                        if gap {
                            [60, 40, 25]
                        } else {
                            [150, 105, 65]
                                .map(|c: u8| (c as i32 + shade + grain).clamp(0, 255) as u8)
                        }
                    }
                    Material::Tiles => {
                        // 30 cm tiles with 1 cm grout.
                        if tx % 60 < 2 || ty % 60 < 2 {
                            [110, 110, 108]
                        } else {
                            [200, 200, 195]
                        }
                    }
                };
                base.map(|c| (c as i32 + n).clamp(0, 255) as u8)
            })
            .collect();
        let mut tape_mask = vec![false; width * height];
        let gaps = {
            let mut state = hash(seed ^ 0x6A95) | 1;
            let mut rnd = move || {
                state = hash(state);
                (state >> 11) as f32 / (1u64 << 53) as f32
            };
            gap_intervals(track.length(), layout.gaps, &mut rnd)
        };
        // With gaps, a texel is tape when the nearest centre-line point within the tape's
        // half-width lies outside every gap, so gaps are cut square across the tape.
        let mut nearest: Vec<(f32, u32)> = if gaps.is_empty() {
            Vec::new()
        } else {
            vec![(f32::MAX, 0); width * height]
        };
        let r = (tape_width / 2.0 * TEXELS_PER_M).ceil() as i64;
        let r2 = (tape_width / 2.0 * TEXELS_PER_M).powi(2);
        let points = if layout.laid { track.points() } else { &[] };
        for (i, &(px, py)) in points.iter().enumerate() {
            let (cx, cy) = (
                (px - origin.0) * TEXELS_PER_M,
                (py - origin.1) * TEXELS_PER_M,
            );
            for dy in -r..=r {
                for dx in -r..=r {
                    let (tx, ty) = (cx as i64 + dx, cy as i64 + dy);
                    let d2 = (tx as f32 - cx).powi(2) + (ty as f32 - cy).powi(2);
                    if d2 <= r2
                        && tx >= 0
                        && ty >= 0
                        && (tx as usize) < width
                        && (ty as usize) < height
                    {
                        let t = ty as usize * width + tx as usize;
                        if nearest.is_empty() {
                            texels[t] = tape;
                            tape_mask[t] = true;
                        } else if d2 < nearest[t].0 {
                            nearest[t] = (d2, i as u32);
                        }
                    }
                }
            }
        }
        let length = track.length();
        for (t, &(d2, i)) in nearest.iter().enumerate() {
            if d2 < f32::MAX && !in_gap(&gaps, track.arc(i as usize), length) {
                texels[t] = tape;
                tape_mask[t] = true;
            }
        }
        let mut floor = Floor {
            origin,
            width,
            height,
            texels,
            wall: [150, 150, 145],
            concrete,
            tape_mask,
            gaps,
        };
        let mut state = hash(seed ^ 0xC1u64) | 1;
        let mut rnd = move || {
            state = hash(state);
            (state >> 11) as f32 / (1u64 << 53) as f32
        };
        let mut placed = 0;
        let mut tries = 0;
        while placed < clutter && tries < clutter * 50 {
            tries += 1;
            let (x, y) = (
                x0 - 0.5 + rnd() * (x1 - x0 + 1.0),
                y0 - 0.5 + rnd() * (y1 - y0 + 1.0),
            );
            let r = 0.04 + rnd() * 0.12;
            if track.nearest((x, y)).1 < r + tape_width + 0.05 {
                continue;
            }
            let colour = if placed % 3 == 0 {
                // Similar hue to the tape, a little duller; or, without decoys, a colour from
                // its own hash, so the draws (and the placement) stay as they were.
                let decoy = tape.map(|c| (c as f32 * (0.75 + 0.2 * rnd())) as u8);
                if look.no_decoys {
                    let h = hash(seed ^ 0xDEC0 ^ placed as u64).to_le_bytes();
                    [h[0], h[1], h[2]]
                } else {
                    decoy
                }
            } else {
                [
                    (rnd() * 255.0) as u8,
                    (rnd() * 255.0) as u8,
                    (rnd() * 255.0) as u8,
                ]
            };
            floor.disc(x, y, r, colour);
            placed += 1;
        }
        let n = track.points().len();
        for k in 0..occlusion {
            let i =
                ((k as f32 + 0.3 + 0.4 * rnd()) / occlusion.max(1) as f32 * n as f32) as usize % n;
            let (x, y) = track.points()[i];
            floor.disc(x, y, 0.05 + rnd() * 0.05, [55, 52, 50]);
        }
        floor.light(look, seed);
        floor
    }

    /// Multiplies the texture by the lighting: a linear gradient across x and dark shadows.
    fn light(&mut self, look: &Look, seed: u64) {
        let mut shadows = Vec::new();
        for k in 0..look.shadows {
            let h = |j: u64| (hash(seed ^ (k as u64 * 31 + j)) % 10_000) as f32 / 10_000.0;
            shadows.push((
                h(1) * self.width as f32,
                h(2) * self.height as f32,
                40.0 + h(3) * 120.0,
                0.2 + h(4) * 0.3,
            ));
        }
        if look.gradient == 0.0 && shadows.is_empty() {
            return;
        }
        for ty in 0..self.height {
            for tx in 0..self.width {
                let u = tx as f32 / self.width.max(1) as f32;
                let mut gain = 1.0 - look.gradient * u;
                for &(sx, sy, r, dx) in &shadows {
                    // Elliptical shadows, twice as long as wide.
                    let (ex, ey) = ((tx as f32 - sx) / (2.0 * r), (ty as f32 - sy) / r);
                    if ex * ex + ey * ey < 1.0 {
                        gain *= 1.0 - dx;
                    }
                }
                let t = &mut self.texels[ty * self.width + tx];
                *t = t.map(|c| (c as f32 * gain) as u8);
            }
        }
    }

    fn disc(&mut self, x: f32, y: f32, r: f32, colour: [u8; 3]) {
        let (cx, cy) = (
            (x - self.origin.0) * TEXELS_PER_M,
            (y - self.origin.1) * TEXELS_PER_M,
        );
        let rt = r * TEXELS_PER_M;
        for ty in (cy - rt).max(0.0) as usize..((cy + rt) as usize + 1).min(self.height) {
            for tx in (cx - rt).max(0.0) as usize..((cx + rt) as usize + 1).min(self.width) {
                if (tx as f32 - cx).powi(2) + (ty as f32 - cy).powi(2) <= rt * rt {
                    self.texels[ty * self.width + tx] = colour;
                    self.tape_mask[ty * self.width + tx] = false;
                }
            }
        }
    }

    /// The floor colour at world point `(x, y)` (concrete beyond the texture).
    #[inline]
    pub fn at(&self, x: f32, y: f32) -> [u8; 3] {
        let tx = ((x - self.origin.0) * TEXELS_PER_M) as isize;
        let ty = ((y - self.origin.1) * TEXELS_PER_M) as isize;
        if tx < 0 || ty < 0 || tx as usize >= self.width || ty as usize >= self.height {
            return self.concrete;
        }
        self.texels[ty as usize * self.width + tx as usize]
    }

    /// Whether world point `(x, y)` shows tape.
    #[inline]
    pub fn is_tape(&self, x: f32, y: f32) -> bool {
        let tx = ((x - self.origin.0) * TEXELS_PER_M) as isize;
        let ty = ((y - self.origin.1) * TEXELS_PER_M) as isize;
        tx >= 0
            && ty >= 0
            && (tx as usize) < self.width
            && (ty as usize) < self.height
            && self.tape_mask[ty as usize * self.width + tx as usize]
    }

    /// Arc-length intervals `(start, end)` (m) of the track with no tape; `end` may pass the
    /// track's length, wrapping to its start.
    pub fn gaps(&self) -> &[(f32, f32)] {
        &self.gaps
    }

    /// The colour of whatever lies above the horizon.
    pub fn wall(&self) -> [u8; 3] {
        self.wall
    }
}

/// A pinhole camera fixed on the robot.
#[derive(Clone, Debug)]
pub struct CameraModel {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Focal length in pixels (D415 colour at 640x480: ~610).
    pub focal: f32,
    /// Height of the lens above the floor (m).
    pub mount_height: f32,
    /// Downward tilt of the optical axis (radians).
    pub tilt: f32,
    /// How far in front of the wheel axle the camera sits (m).
    pub mount_forward: f32,
    /// Vignetting strength S, 0..=1: a pixel at distance r from the image centre is scaled by
    /// `max(0, 1 - S * (r / r_corner)^2)`, r_corner being the centre-to-corner distance, before
    /// the sensor noise. 0 = none (the centre is never darkened); 1 = black corners.
    pub vignette: f32,
    /// Per pixel: the floor point in the robot frame (forward, left), or `None` above the
    /// horizon / beyond 8 m.
    rays: Vec<Option<(f32, f32)>>,
}

impl CameraModel {
    /// A camera of `width` x `height` with the D415's field of view (fx = fy = 610 at 640 px).
    pub fn d415(width: usize, height: usize, mount_height: f32, tilt_deg: f32) -> CameraModel {
        let mut c = CameraModel {
            width,
            height,
            focal: 610.0 * width as f32 / 640.0,
            mount_height,
            tilt: tilt_deg.to_radians(),
            mount_forward: 0.2,
            vignette: 0.0,
            rays: vec![],
        };
        c.rays = c.cast();
        c
    }

    fn cast(&self) -> Vec<Option<(f32, f32)>> {
        let (cx, cy) = (
            (self.width as f32 - 1.0) / 2.0,
            (self.height as f32 - 1.0) / 2.0,
        );
        let (sp, cp) = self.tilt.sin_cos();
        let mut rays = Vec::with_capacity(self.width * self.height);
        for v in 0..self.height {
            for u in 0..self.width {
                let (xn, yn) = ((u as f32 - cx) / self.focal, (v as f32 - cy) / self.focal);
                // Ray in (forward, left, up): optical axis (cos, 0, -sin), image down
                // (-sin, 0, -cos), image right (0, -1, 0).
                let (f, l, up) = (cp - yn * sp, -xn, -sp - yn * cp);
                rays.push(if up < -1e-3 {
                    let t = self.mount_height / -up;
                    let (gf, gl) = (t * f + self.mount_forward, t * l);
                    (gf * gf + gl * gl < 64.0).then_some((gf, gl))
                } else {
                    None
                });
            }
        }
        rays
    }

    /// The ground-truth line mask of the view from `pose`: 255 where the pixel sees tape.
    pub fn render_mask(&self, floor: &Floor, pose: (f32, f32, f32), out: &mut [u8]) {
        let (x, y, th) = pose;
        let (s, c) = th.sin_cos();
        for (ray, m) in self.rays.iter().zip(out.iter_mut()) {
            *m = match ray {
                Some((f, l)) if floor.is_tape(x + f * c - l * s, y + f * s + l * c) => 255,
                _ => 0,
            };
        }
    }

    /// Renders the view from pose `(x, y, heading)` into `out` (RGB, `width * height * 3`),
    /// with `gain` for the lighting, the lens's [vignetting](CameraModel::vignette) and `noise`
    /// (± levels) of sensor noise seeded by `seed`.
    pub fn render(
        &self,
        floor: &Floor,
        pose: (f32, f32, f32),
        gain: f32,
        noise: u8,
        seed: u64,
        out: &mut [u8],
    ) {
        self.render_exposure(floor, &[pose], gain, noise, seed, out);
    }

    /// As [`render`](CameraModel::render), for an exposure during which the camera moved
    /// through `poses` (at least one): each pixel is the mean of what it saw from each pose,
    /// which is motion blur. One pose gives exactly [`render`](CameraModel::render).
    pub fn render_exposure(
        &self,
        floor: &Floor,
        poses: &[(f32, f32, f32)],
        gain: f32,
        noise: u8,
        seed: u64,
        out: &mut [u8],
    ) {
        let at: Vec<(f32, f32, f32, f32)> = poses
            .iter()
            .map(|&(x, y, th)| {
                let (s, c) = th.sin_cos();
                (x, y, s, c)
            })
            .collect();
        let share = 1.0 / at.len().max(1) as f32;
        let wall = floor.wall().map(f32::from);
        let (cx, cy) = (
            (self.width as f32 - 1.0) / 2.0,
            (self.height as f32 - 1.0) / 2.0,
        );
        let corner2 = (cx * cx + cy * cy).max(1.0);
        // Row by row, in passes that each do one thing (the floor's colour, the lens, the
        // sensor noise, then the sum), so the last, per-channel pass runs in vector lanes.
        // Without vignetting or noise the lens is 1 and the noise 0, which change nothing.
        let mut seen = vec![0.0f32; self.width * 3];
        let mut lens = vec![1.0f32; self.width];
        let mut grain = vec![0.0f32; self.width];
        // The same remainder as `%`, by multiplication: a 64-bit division per pixel was half
        // the frame's time.
        let levels = StrengthReducedU64::new(2 * noise as u64 + 1);
        let rows = self.rays.chunks_exact(self.width);
        for (v, (rays, row)) in rows.zip(out.chunks_exact_mut(self.width * 3)).enumerate() {
            if let [(x, y, s, c)] = at[..] {
                for (ray, rgb) in rays.iter().zip(seen.chunks_exact_mut(3)) {
                    rgb.copy_from_slice(&match ray {
                        Some((f, l)) => floor
                            .at(x + f * c - l * s, y + f * s + l * c)
                            .map(f32::from),
                        None => wall,
                    });
                }
            } else {
                for (ray, rgb) in rays.iter().zip(seen.chunks_exact_mut(3)) {
                    let Some((f, l)) = ray else {
                        rgb.copy_from_slice(&wall);
                        continue;
                    };
                    let mut sum = [0.0f32; 3];
                    for &(x, y, s, c) in &at {
                        let p = floor.at(x + f * c - l * s, y + f * s + l * c);
                        for (s, v) in sum.iter_mut().zip(p) {
                            *s += f32::from(v);
                        }
                    }
                    rgb.copy_from_slice(&sum.map(|v| v * share));
                }
            }
            if self.vignette > 0.0 {
                let dv = v as f32 - cy;
                for (u, lens) in lens.iter_mut().enumerate() {
                    let du = u as f32 - cx;
                    *lens = (1.0 - self.vignette * (du * du + dv * dv) / corner2).max(0.0);
                }
            }
            if noise > 0 {
                let first = v * self.width;
                for (u, n) in grain.iter_mut().enumerate() {
                    *n = (hash((first + u) as u64 ^ seed) % levels) as f32 - noise as f32;
                }
            }
            let pixels = row.chunks_exact_mut(3).zip(seen.chunks_exact(3));
            for ((px, rgb), (lens, n)) in pixels.zip(lens.iter().zip(&grain)) {
                for k in 0..3 {
                    px[k] = (rgb[k] * gain * lens + n).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}
