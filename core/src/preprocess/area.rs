//! Area downsampling of a 0/255 mask, reproducing `cv2.resize(..., interpolation=INTER_AREA)`.
//!
//! OpenCV has two code paths, and both are reproduced operation for operation:
//!
//! - **integer ratio** (`1 / (dst / src)` within `f64::EPSILON` of an integer on both axes, e.g.
//!   640x480 → 32x32 in 20x15 blocks): the integer block sum times `1.0f32 / area`, rounded half to
//!   even;
//! - **any other ratio**: per-axis tables of fractional pixel weights in `f32` (`computeResizeAreaTab`),
//!   a weighted row sum per cell, then rows accumulated with their vertical weights, rounded half to
//!   even. Float additions happen in the same order as OpenCV's, so the bits agree.
//!
//! Because the mask holds only 0 and 255, a row contributes to a cell only through its line pixels,
//! and a line pixel inside a cell always adds the same `255 * weight`; the streaming pass therefore
//! only needs, per row, the count of interior line pixels and the two fractional edge pixels.

use super::grid::MAX_GRID_SIDE;

/// The pixels one output cell reads along one axis.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Span {
    /// First pixel with the full weight `mid`.
    pub start: u16,
    /// One past the last pixel with weight `mid`.
    pub end: u16,
    /// Weight of pixel `start - 1`; 0 when the cell does not read it.
    pub left: f32,
    /// Weight of each pixel in `start..end`.
    pub mid: f32,
    /// Weight of pixel `end`; 0 when the cell does not read it.
    pub right: f32,
}

impl Span {
    /// A span reading nothing (placeholder before planning).
    pub const ZERO: Span = Span {
        start: 0,
        end: 0,
        left: 0.0,
        mid: 0.0,
        right: 0.0,
    };

    /// Whether the cell reads pixel `start - 1` (a fractional left edge).
    pub fn has_left(&self) -> bool {
        self.left > 0.0
    }

    /// Whether the cell reads pixel `end` (a fractional right edge).
    pub fn has_right(&self) -> bool {
        self.right > 0.0
    }

    /// First pixel index this cell reads.
    pub fn first(&self) -> usize {
        self.start as usize - self.has_left() as usize
    }

    /// Last pixel index this cell reads.
    pub fn last(&self) -> usize {
        if self.has_right() {
            self.end as usize
        } else {
            self.end as usize - 1
        }
    }

    /// The weight of pixel `i` in this cell, if it reads it.
    pub fn weight(&self, i: usize) -> Option<f32> {
        if self.has_left() && i + 1 == self.start as usize {
            Some(self.left)
        } else if i >= self.start as usize && i < self.end as usize {
            Some(self.mid)
        } else if self.has_right() && i == self.end as usize {
            Some(self.right)
        } else {
            None
        }
    }
}

fn floor(x: f64) -> f64 {
    (x as i64) as f64
}

fn ceil(x: f64) -> f64 {
    let f = floor(x);
    if f < x { f + 1.0 } else { f }
}

/// OpenCV's `scale = 1 / (dst / src)` along one axis.
pub(crate) fn scale(src: usize, dst: usize) -> f64 {
    1.0 / (dst as f64 / src as f64)
}

/// Whether OpenCV takes its integer fast path for these sizes.
pub(crate) fn is_integer_ratio(src: usize, dst: usize) -> bool {
    let s = scale(src, dst);
    let rounded = floor(s + 0.5);
    (s - rounded).abs() < f64::EPSILON
}

/// Fills `spans[..dst]` like OpenCV's `computeResizeAreaTab` for `src >= dst >= 1`.
pub(crate) fn spans(src: usize, dst: usize, spans: &mut [Span; MAX_GRID_SIDE]) {
    let scale = scale(src, dst);
    let ssize = src as f64;
    for (d, span) in spans.iter_mut().enumerate().take(dst) {
        let fsx1 = d as f64 * scale;
        let fsx2 = fsx1 + scale;
        let cell = scale.min(ssize - fsx1);
        let mut sx1 = ceil(fsx1) as i64;
        let mut sx2 = floor(fsx2) as i64;
        sx2 = sx2.min(src as i64 - 1);
        sx1 = sx1.min(sx2);
        let has_left = sx1 as f64 - fsx1 > 1e-3;
        let has_right = fsx2 - sx2 as f64 > 1e-3;
        *span = Span {
            start: sx1 as u16,
            end: sx2 as u16,
            left: if has_left {
                ((sx1 as f64 - fsx1) / cell) as f32
            } else {
                0.0
            },
            mid: (1.0 / cell) as f32,
            right: if has_right {
                ((fsx2 - sx2 as f64).min(1.0).min(cell) / cell) as f32
            } else {
                0.0
            },
        };
    }
}

/// `cvRound` for a non-negative `f32` below 2^23, saturated to a byte like `saturate_cast<uchar>`.
#[inline]
pub(crate) fn round_to_u8(x: f32) -> u8 {
    let t = x as u32;
    let frac = x - t as f32;
    let r = if frac > 0.5 || (frac == 0.5 && t & 1 == 1) {
        t + 1
    } else {
        t
    };
    r.min(255) as u8
}

/// The float row sum OpenCV forms for one cell of one mask row: the edge pixels and `interior`
/// line pixels, each adding `255 * weight`, in pixel order.
#[inline]
pub(crate) fn row_sum(span: &Span, left_on: bool, interior: u32, right_on: bool) -> f32 {
    let mut b = 0.0f32;
    if span.has_left() && left_on {
        b += 255.0 * span.left;
    }
    let step = 255.0 * span.mid;
    for _ in 0..interior {
        b += step;
    }
    if span.has_right() && right_on {
        b += 255.0 * span.right;
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_ratio_detection_follows_opencv() {
        assert!(is_integer_ratio(640, 32));
        assert!(is_integer_ratio(480, 32));
        assert!(is_integer_ratio(32, 32));
        assert!(!is_integer_ratio(100, 32));
        // 392 / 8 = 49, but 1 / (8 / 392) = 49.000000000000007: OpenCV takes the float path.
        assert!(!is_integer_ratio(392, 8));
    }

    #[test]
    fn spans_cover_every_pixel_with_weights_summing_to_one() {
        let mut s = [Span::default(); MAX_GRID_SIDE];
        for (src, dst) in [(100, 32), (45, 32), (641, 32), (50, 7)] {
            spans(src, dst, &mut s);
            let mut covered = [0u8; 700];
            for span in &s[..dst] {
                let total: f32 = (span.first()..=span.last())
                    .map(|i| span.weight(i).unwrap())
                    .sum();
                assert!((total - 1.0).abs() < 1e-4, "{src}->{dst}: {total}");
                for c in &mut covered[span.first()..=span.last()] {
                    *c += 1;
                }
            }
            assert!(covered[..src].iter().all(|&c| c >= 1), "{src}->{dst}");
            assert_eq!(s[dst - 1].last(), src - 1);
        }
    }

    #[test]
    fn rounding_is_half_to_even() {
        assert_eq!(round_to_u8(127.5), 128);
        assert_eq!(round_to_u8(126.5), 126);
        assert_eq!(round_to_u8(126.49), 126);
        assert_eq!(round_to_u8(0.0), 0);
        assert_eq!(round_to_u8(300.0), 255);
    }
}
