//! Per-pixel colour conversions, integer-exact with OpenCV's 8-bit code paths.
//!
//! Both conversions were checked against OpenCV on every possible input (all 2^24 RGB colours,
//! all 2^24 Y/U/V triples); the workspace test `exhaustive_colour_conversions` repeats that check
//! against CRCs produced by `tools/scripts/golden.py`.

/// Fixed-point shift of the YUV→RGB coefficients.
const YUV_SHIFT: u32 = 20;
const CY: i32 = 1_220_542;
const CUB: i32 = 2_116_026;
const CUG: i32 = -409_993;
const CVG: i32 = -852_492;
const CVR: i32 = 1_673_527;

#[inline(always)]
const fn sat_u8(x: i32) -> u8 {
    if x < 0 {
        0
    } else if x > 255 {
        255
    } else {
        x as u8
    }
}

/// One pixel of a YUYV macropixel to RGB, as `cv2.COLOR_YUV2RGB_YUYV` (BT.601, limited range).
///
/// `y` is the pixel's own luma; `u` and `v` are shared by the two pixels of the macropixel.
#[inline(always)]
pub const fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let luma = if y > 16 { (y as i32 - 16) * CY } else { 0 };
    let base = luma + (1 << (YUV_SHIFT - 1));
    let u = u as i32 - 128;
    let v = v as i32 - 128;
    [
        sat_u8((base + CVR * v) >> YUV_SHIFT),
        sat_u8((base + CVG * v + CUG * u) >> YUV_SHIFT),
        sat_u8((base + CUB * u) >> YUV_SHIFT),
    ]
}

/// Both pixels of a YUYV macropixel `[Y0, U, Y1, V]` to RGB; the chroma terms are shared.
#[inline(always)]
pub fn yuyv_pair_to_rgb([y0, u, y1, v]: [u8; 4]) -> [[u8; 3]; 2] {
    let half = 1 << (YUV_SHIFT - 1);
    let (u, v) = (u as i32 - 128, v as i32 - 128);
    let (ruv, guv, buv) = (half + CVR * v, half + CVG * v + CUG * u, half + CUB * u);
    let px = |y: u8| {
        let luma = (y as i32 - 16).max(0) * CY;
        [
            ((luma + ruv) >> YUV_SHIFT).clamp(0, 255) as u8,
            ((luma + guv) >> YUV_SHIFT).clamp(0, 255) as u8,
            ((luma + buv) >> YUV_SHIFT).clamp(0, 255) as u8,
        ]
    };
    [px(y0), px(y1)]
}

const HSV_SHIFT: u32 = 12;

/// `round((num << 12) / (den * i))` for i in 1..=255, 0 at i = 0. No ties occur for the two
/// tables below, so rounding half up equals OpenCV's `cvRound`.
const fn div_table(num: i64, den: i64) -> [i32; 256] {
    let mut t = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        let d = den * i as i64;
        t[i] = (((num << HSV_SHIFT) * 2 + d) / (2 * d)) as i32;
        i += 1;
    }
    t
}

/// `S` divisor table: `round((255 << 12) / v)`.
static SDIV: [i32; 256] = div_table(255, 1);
/// `H` divisor table: `round((180 << 12) / (6 * diff))`.
static HDIV: [i32; 256] = div_table(180, 6);

/// RGB to HSV as `cv2.COLOR_RGB2HSV` on 8-bit data: H in 0..=179, S and V in 0..=255.
#[inline(always)]
pub fn rgb_to_hsv([r, g, b]: [u8; 3]) -> [u8; 3] {
    let v = r.max(g).max(b);
    let diff = (v - r.min(g).min(b)) as i32;
    let (r, g, b, vi) = (r as i32, g as i32, b as i32, v as i32);
    let s = (diff * SDIV[v as usize] + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
    let h = if vi == r {
        g - b
    } else if vi == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let mut h = (h * HDIV[diff as usize] + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
    if h < 0 {
        h += 180;
    }
    [h as u8, s as u8, v]
}

/// `[0, S, V]` of [`rgb_to_hsv`], for trees that never read hue.
#[inline(always)]
pub fn rgb_to_sv([r, g, b]: [u8; 3]) -> [u8; 3] {
    let v = r.max(g).max(b);
    let diff = (v - r.min(g).min(b)) as i32;
    let s = (diff * SDIV[v as usize] + (1 << (HSV_SHIFT - 1))) >> HSV_SHIFT;
    [0, s as u8, v]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primaries_match_opencv() {
        // Values printed by OpenCV 5.1 `cv2.cvtColor(..., cv2.COLOR_RGB2HSV)`.
        assert_eq!(rgb_to_hsv([255, 0, 0]), [0, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 255, 0]), [60, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 0, 255]), [120, 255, 255]);
        assert_eq!(rgb_to_hsv([255, 0, 1]), [0, 255, 255]);
        assert_eq!(rgb_to_hsv([10, 200, 37]), [64, 242, 200]);
        assert_eq!(rgb_to_hsv([0, 0, 0]), [0, 0, 0]);
        assert_eq!(rgb_to_hsv([128, 128, 128]), [0, 0, 128]);
    }

    #[test]
    fn pair_conversion_equals_per_pixel_conversion() {
        // Every luma with every chroma (the YUYV row kernel runs the pair form).
        for u in 0..=255u8 {
            for v in 0..=255u8 {
                for y in 0..=255u8 {
                    let [a, b] = yuyv_pair_to_rgb([y, u, 255 - y, v]);
                    assert_eq!(a, yuv_to_rgb(y, u, v), "{y} {u} {v}");
                    assert_eq!(b, yuv_to_rgb(255 - y, u, v), "{} {u} {v}", 255 - y);
                }
            }
        }
        for c in [[1u8, 2, 3], [200, 10, 90], [0, 0, 0], [255, 255, 0]] {
            assert_eq!(rgb_to_sv(c)[1..], rgb_to_hsv(c)[1..]);
        }
    }

    #[test]
    fn yuv_values_match_opencv() {
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
        assert_eq!(yuv_to_rgb(0, 128, 128), [0, 0, 0]);
        assert_eq!(yuv_to_rgb(100, 30, 200), [213, 78, 0]);
    }
}
