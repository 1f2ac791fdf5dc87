//! Gaussian blur kernels with OpenCV's fixed sigma-0 weights and `BORDER_REFLECT_101`.
//!
//! For `cv2.GaussianBlur(img, (k, k), 0)` on 8-bit data OpenCV uses exact small-integer kernels,
//! and the result is `(sum_ij k_i k_j p_ij + half) >> bits`. The 2-D sum is separable in exact
//! integer arithmetic, so a vertical then horizontal pass gives the same bits.

/// Gaussian blur size; `None` is OpenCV's k = 1 (no blur).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Blur {
    /// k = 1: pixels pass unchanged.
    None,
    /// 3x3, weights `[1 2 1] / 4` per axis.
    K3,
    /// 5x5, weights `[1 4 6 4 1] / 16` per axis.
    #[default]
    K5,
    /// 7x7, weights `[4 14 28 36 28 14 4] / 128` per axis.
    K7,
}

impl Blur {
    /// The blur with kernel size `k` (1, 3, 5 or 7), or `None` for any other size.
    pub const fn from_size(k: usize) -> Option<Blur> {
        match k {
            1 => Some(Blur::None),
            3 => Some(Blur::K3),
            5 => Some(Blur::K5),
            7 => Some(Blur::K7),
            _ => None,
        }
    }

    /// Kernel size k.
    pub const fn size(self) -> usize {
        self.weights().len()
    }

    /// Pixels on each side of the centre (k / 2).
    pub const fn radius(self) -> usize {
        self.size() / 2
    }

    /// Per-axis integer weights.
    pub const fn weights(self) -> &'static [u16] {
        match self {
            Blur::None => &[1],
            Blur::K3 => &[1, 2, 1],
            Blur::K5 => &[1, 4, 6, 4, 1],
            Blur::K7 => &[4, 14, 28, 36, 28, 14, 4],
        }
    }

    /// Right shift that divides the 2-D weighted sum by the total weight.
    pub const fn shift(self) -> u32 {
        match self {
            Blur::None => 0,
            Blur::K3 => 4,
            Blur::K5 => 8,
            Blur::K7 => 14,
        }
    }
}

/// `BORDER_REFLECT_101` (`dcb|abcd|cba`): index `i` (which may lie up to `n - 1` outside the
/// range) mapped into `0..n`. Callers keep `n` larger than the kernel radius; the result is
/// clamped so an out-of-contract call still cannot index out of bounds.
#[inline(always)]
pub const fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    let j = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    if j < 0 {
        0
    } else if j >= n {
        (n - 1) as usize
    } else {
        j as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_the_shift() {
        for b in [Blur::None, Blur::K3, Blur::K5, Blur::K7] {
            let s: u32 = b.weights().iter().map(|&w| w as u32).sum();
            assert_eq!(s * s, 1 << b.shift(), "{b:?}");
            assert_eq!(Blur::from_size(b.size()), Some(b));
        }
        assert_eq!(Blur::from_size(4), None);
    }

    #[test]
    fn reflect_101_mirrors_without_repeating_the_edge() {
        let got: [usize; 9] = core::array::from_fn(|k| reflect101(k as isize - 3, 4));
        // d c b | a b c d | c b  for abcd = 0123
        assert_eq!(got, [3, 2, 1, 0, 1, 2, 3, 2, 1]);
    }
}
