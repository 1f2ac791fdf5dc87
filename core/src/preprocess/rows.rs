//! Row kernels of the fused pass, on planar rows (one slice per channel).
//!
//! Each kernel is a plain loop over slices with no data-dependent branches or table lookups, so
//! the compiler vectorises it; each computes exactly what the per-pixel definitions in
//! [`color`](super::color) and [`blur`](super::blur) compute, which the tests check on every
//! colour and against the stage-by-stage reference.

use super::blur;
use crate::tree::{Node, Tree};

/// YUYV bytes to planar RGB: `src` starts at the macropixel holding the first pixel, and `odd`
/// says the first pixel is that macropixel's second one. `yuv` is scratch of the row's width:
/// the bytes are first spread into full-width Y, U and V planes so that the fixed-point
/// conversion runs as one branch-free elementwise loop.
#[inline(always)]
pub(crate) fn yuyv_to_planar(
    src: &[u8],
    odd: bool,
    [r, g, b]: [&mut [u8]; 3],
    [yp, up, vp]: [&mut [u8]; 3],
) {
    let n = r
        .len()
        .min(g.len())
        .min(b.len())
        .min(yp.len())
        .min(up.len())
        .min(vp.len());
    if n == 0 {
        return;
    }
    let (first, src) = if odd {
        (yp[0], up[0], vp[0]) = (src[2], src[1], src[3]);
        (1, &src[4..])
    } else {
        (0, src)
    };
    let planes = yp[first..n]
        .chunks_exact_mut(2)
        .zip(up[first..n].chunks_exact_mut(2))
        .zip(vp[first..n].chunks_exact_mut(2));
    for (m, ((y, u), v)) in src.chunks_exact(4).zip(planes) {
        (y[0], y[1], u[0], u[1], v[0], v[1]) = (m[0], m[2], m[1], m[1], m[3], m[3]);
    }
    if (n - first) % 2 == 1 {
        // A last pixel that is the first of its macropixel.
        let m = &src[(n - first - 1) * 2..];
        (yp[n - 1], up[n - 1], vp[n - 1]) = (m[0], m[1], m[3]);
    }
    let it = r[..n].iter_mut().zip(&mut g[..n]).zip(&mut b[..n]);
    for (((r, g), b), ((&y, &u), &v)) in it.zip(yp[..n].iter().zip(&up[..n]).zip(&vp[..n])) {
        [*r, *g, *b] = super::color::yuv_to_rgb(y, u, v);
    }
}

/// Interleaved 3-byte pixels to planar rows; `order` gives the source byte of R, G and B.
#[inline(always)]
pub(crate) fn interleaved_to_planar(src: &[u8], order: [usize; 3], [r, g, b]: [&mut [u8]; 3]) {
    for (i, p) in src
        .chunks_exact(3)
        .take(r.len().min(g.len()).min(b.len()))
        .enumerate()
    {
        r[i] = p[order[0]];
        g[i] = p[order[1]];
        b[i] = p[order[2]];
    }
}

/// `out[x] = Σ_i weights[i] * rows[i][x]`, the vertical pass of the blur (sums below 2^16).
#[inline(always)]
pub(crate) fn vertical_sum<const K: usize>(rows: [&[u8]; K], weights: [u16; K], out: &mut [u16]) {
    let n = rows.iter().fold(out.len(), |n, r| n.min(r.len()));
    // Every view exactly `n` long, so the indexing below needs no bounds checks.
    let rows = rows.map(|r| &r[..n]);
    for (x, o) in out[..n].iter_mut().enumerate() {
        let mut acc = 0u16;
        for (row, &w) in rows.iter().zip(&weights) {
            acc += w * row[x] as u16;
        }
        *o = acc;
    }
}

/// The horizontal pass: `out[x] = (Σ_j weights[j] * vsum[x + j - r] + half) >> shift` with
/// `BORDER_REFLECT_101`, accumulated in `A`, which must hold `255 * (Σ weights)^2 + half`.
/// `edges` says which ends of the row are the image's: the `r` outputs at an end that is not
/// (a strip's inner border) would need pixels beyond it, and are left as they were.
#[inline(always)]
pub(crate) fn horizontal_blur<A, const K: usize>(
    vsum: &[u16],
    weights: [u16; K],
    shift: u32,
    edges: [bool; 2],
    out: &mut [u8],
) where
    A: Copy
        + From<u16>
        + core::ops::Add<Output = A>
        + core::ops::Mul<Output = A>
        + core::ops::Shr<u32, Output = A>
        + TryInto<u8>,
{
    let r = K / 2;
    let n = vsum.len().min(out.len());
    let half = A::from(1u16 << (shift - 1));
    let weights = weights.map(A::from);
    let finish = |acc: A| -> u8 { ((acc + half) >> shift).try_into().unwrap_or(u8::MAX) };
    let edge = r.min(n);
    let left = if edges[0] { 0..edge } else { 0..0 };
    let right = if edges[1] {
        n.saturating_sub(r).max(edge)..n
    } else {
        n..n
    };
    for x in left.chain(right) {
        let mut acc = A::from(0);
        for (j, &w) in weights.iter().enumerate() {
            acc =
                acc + w * A::from(vsum[blur::reflect101(x as isize + j as isize - r as isize, n)]);
        }
        out[x] = finish(acc);
    }
    if n > 2 * r {
        // Interior: K shifted views of the sums, all of the same length, so no bounds checks.
        let m = n - 2 * r;
        let taps: [&[u16]; K] = core::array::from_fn(|j| &vsum[j..j + m]);
        for (x, o) in out[r..n - r].iter_mut().enumerate() {
            let mut acc = A::from(0);
            for (tap, &w) in taps.iter().zip(&weights) {
                acc = acc + w * A::from(tap[x]);
            }
            *o = finish(acc);
        }
    }
}

/// `V = max(r, g, b)` and `diff = V - min(r, g, b)`.
#[inline(always)]
pub(crate) fn value_and_range(rgb: [&[u8]; 3], v: &mut [u8], diff: &mut [u8]) {
    let [r, g, b] = rgb;
    for ((((v, d), &r), &g), &b) in v.iter_mut().zip(diff.iter_mut()).zip(r).zip(g).zip(b) {
        let max = r.max(g).max(b);
        *v = max;
        *d = max - r.min(g).min(b);
    }
}

/// [`value_and_range`] and [`saturation`] in one pass, for rows whose saturation is needed.
#[inline(always)]
pub(crate) fn value_range_saturation(rgb: [&[u8]; 3], v: &mut [u8], diff: &mut [u8], s: &mut [u8]) {
    let [r, g, b] = rgb;
    let outs = v.iter_mut().zip(diff.iter_mut()).zip(s.iter_mut());
    for (((v, d), s), ((&r, &g), &b)) in outs.zip(r.iter().zip(g).zip(b)) {
        let max = r.max(g).max(b);
        let range = max - r.min(g).min(b);
        (*v, *d) = (max, range);
        let sdiv = round_small(1_044_480.0 / max.max(1) as f32);
        *s = ((range as i32 * sdiv + 2048) >> 12) as u8;
    }
}

/// OpenCV's `S = (diff * round((255 << 12) / V) + 2048) >> 12` (the pipeline uses the fused
/// [`value_range_saturation`]; this single-purpose form is the one the tests check first). The
/// divisor is computed as
/// `1044480.0 / V` in `f32`, rounded rather than read from a table, so the loop vectorises; for
/// every V in 1..=255 this equals OpenCV's table entry (checked exhaustively by the tests).
#[cfg(test)]
pub(crate) fn saturation(v: &[u8], diff: &[u8], s: &mut [u8]) {
    for ((s, &v), &d) in s.iter_mut().zip(v).zip(diff) {
        let sdiv = round_small(1_044_480.0 / v.max(1) as f32);
        *s = ((d as i32 * sdiv + 2048) >> 12) as u8;
    }
}

/// Rounds `0 <= q < 2^23` to the nearest integer without a float-to-int conversion (whose
/// saturating semantics stop vectorisation): adding 2^23 leaves exactly `round(q)` in the
/// mantissa bits. No divisor used here is a tie, so the tie rule does not matter.
#[inline(always)]
fn round_small(q: f32) -> i32 {
    ((q + 8_388_608.0).to_bits() & 0x007F_FFFF) as i32
}

/// OpenCV's hue (0..=179) from the planar pixel, its V and its range, with the divisor
/// `round((180 << 12) / (6 * diff))` computed in `f32` as for [`saturation`].
#[inline(always)]
pub(crate) fn hue(rgb: [&[u8]; 3], v: &[u8], diff: &[u8], h: &mut [u8]) {
    let [r, g, b] = rgb;
    let it = h.iter_mut().zip(v).zip(diff).zip(r).zip(g).zip(b);
    for (((((h, &v), &d), &r), &g), &b) in it {
        let (r, g, b, d) = (r as i32, g as i32, b as i32, d as i32);
        let hdiv = round_small(122_880.0 / d.max(1) as f32);
        let num = if v as i32 == r {
            g - b
        } else if v as i32 == g {
            b - r + 2 * d
        } else {
            r - g + 4 * d
        };
        let x = (num * hdiv + 2048) >> 12;
        *h = (x + if x < 0 { 180 } else { 0 }) as u8;
    }
}

/// `line[x] = 0xFF` where `tree` says line for the pixel with channels `hsv[0..3][x]`.
///
/// Instead of walking the tree per pixel (a chain of dependent loads), every path from the root
/// to a "line" leaf is applied to the whole row as a conjunction of comparisons, one vectorised
/// pass per comparison; the row's verdict is the union of the paths. `acc` is scratch.
#[inline(always)]
pub(crate) fn tree_row(tree: &Tree, hsv: [&[u8]; 3], line: &mut [u8], acc: &mut [u8]) {
    line.fill(0);
    let nodes = tree.nodes();
    // Depth-first walk; the literal of an entry is the comparison on the edge from its parent.
    let mut stack: heapless::Vec<(u8, u8, [u8; 3]), 64> = heapless::Vec::new();
    let mut path = [[0u8; 3]; 64];
    let _ = stack.push((0, 0, [0; 3]));
    while let Some((n, depth, literal)) = stack.pop() {
        let depth = depth as usize;
        if depth > 0 {
            path[(depth - 1) & 63] = literal;
        }
        match nodes.get(n as usize) {
            Some(&Node::Split {
                channel,
                le,
                left,
                right,
            }) => {
                let c = channel.index() as u8;
                // At most one entry per node is ever pushed, so the stack cannot overflow.
                let _ = stack.push((right, depth as u8 + 1, [c, le, 0]));
                let _ = stack.push((left, depth as u8 + 1, [c, le, 1]));
            }
            Some(&Node::Leaf(true)) => {
                acc.fill(0xFF);
                for &[c, le, left] in &path[..depth.min(64)] {
                    let plane = hsv[c as usize % 3];
                    let want = left == 1;
                    for (a, &p) in acc.iter_mut().zip(plane) {
                        *a &= if (p <= le) == want { 0xFF } else { 0 };
                    }
                }
                for (l, &a) in line.iter_mut().zip(acc.iter()) {
                    *l |= a;
                }
            }
            Some(&Node::Leaf(false)) | None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preprocess::color::{rgb_to_hsv, yuv_to_rgb};

    #[test]
    fn planar_hsv_equals_the_per_pixel_definition_on_every_colour() {
        let (mut v, mut d, mut s, mut h) = ([0u8; 256], [0u8; 256], [0u8; 256], [0u8; 256]);
        let b: [u8; 256] = core::array::from_fn(|i| i as u8);
        for r in 0..=255u8 {
            for g in 0..=255u8 {
                let (rr, gg) = ([r; 256], [g; 256]);
                value_and_range([&rr, &gg, &b], &mut v, &mut d);
                saturation(&v, &d, &mut s);
                hue([&rr, &gg, &b], &v, &d, &mut h);
                for i in 0..256 {
                    assert_eq!(
                        [h[i], s[i], v[i]],
                        rgb_to_hsv([r, g, i as u8]),
                        "{r} {g} {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn planar_yuyv_handles_odd_starts_and_odd_lengths() {
        let src: [u8; 16] = core::array::from_fn(|i| (i * 37 + 11) as u8);
        let px = |x: usize| {
            let m = &src[(x / 2) * 4..];
            yuv_to_rgb(if x.is_multiple_of(2) { m[0] } else { m[2] }, m[1], m[3])
        };
        for (start, len) in [(0, 8), (1, 7), (1, 4), (0, 5), (3, 1)] {
            let (mut r, mut g, mut b) = ([0u8; 8], [0u8; 8], [0u8; 8]);
            let mut scratch = [[0u8; 8]; 3];
            let [sy, su, sv] = &mut scratch;
            yuyv_to_planar(
                &src[(start / 2) * 4..],
                start % 2 == 1,
                [&mut r[..len], &mut g[..len], &mut b[..len]],
                [&mut sy[..len], &mut su[..len], &mut sv[..len]],
            );
            for i in 0..len {
                assert_eq!(
                    [r[i], g[i], b[i]],
                    px(start + i),
                    "start {start} len {len} at {i}"
                );
            }
        }
    }
}
