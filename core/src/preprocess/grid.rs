//! The binary occupancy grid the networks read.

/// Largest grid side supported (cells per axis).
pub const MAX_GRID_SIDE: usize = 64;
const WORDS: usize = MAX_GRID_SIDE * MAX_GRID_SIDE / 64;

/// A binarised grid, row-major, row 0 at the top of the image, bit 1 = line.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Grid {
    width: u8,
    height: u8,
    bits: [u64; WORDS],
}

impl Grid {
    /// An all-zero grid; sides are clamped to `1..=MAX_GRID_SIDE`.
    pub const fn new(width: usize, height: usize) -> Grid {
        const fn clamp(v: usize) -> u8 {
            if v == 0 {
                1
            } else if v > MAX_GRID_SIDE {
                MAX_GRID_SIDE as u8
            } else {
                v as u8
            }
        }
        Grid {
            width: clamp(width),
            height: clamp(height),
            bits: [0; WORDS],
        }
    }

    /// Cells per row.
    pub const fn width(&self) -> usize {
        self.width as usize
    }

    /// Rows.
    pub const fn height(&self) -> usize {
        self.height as usize
    }

    /// Number of cells (`width * height`).
    pub const fn len(&self) -> usize {
        self.width() * self.height()
    }

    /// Always false: a grid has at least one cell.
    pub const fn is_empty(&self) -> bool {
        false
    }

    /// Cell at column `x`, row `y`; `false` outside the grid.
    pub fn get(&self, x: usize, y: usize) -> bool {
        x < self.width() && y < self.height() && self.bit(y * self.width() + x)
    }

    /// Cell number `i` in row-major order; `false` past the end.
    pub fn bit(&self, i: usize) -> bool {
        i < self.len() && (self.bits[i / 64] >> (i % 64)) & 1 == 1
    }

    /// Sets cell number `i` (row-major); ignored past the end.
    pub fn set_bit(&mut self, i: usize, value: bool) {
        if i < self.len() {
            let mask = 1u64 << (i % 64);
            if value {
                self.bits[i / 64] |= mask;
            } else {
                self.bits[i / 64] &= !mask;
            }
        }
    }

    /// Number of cells set.
    pub fn count_ones(&self) -> u32 {
        self.bits.iter().map(|w| w.count_ones()).sum()
    }

    /// All cells in row-major order.
    pub fn iter(&self) -> impl Iterator<Item = bool> + '_ {
        (0..self.len()).map(|i| self.bit(i))
    }

    /// The indices of the set cells, in order (word by word, not cell by cell).
    pub fn ones(&self) -> impl Iterator<Item = usize> + '_ {
        self.words()
            .iter()
            .enumerate()
            .flat_map(|(k, &word)| set_bits(word).map(move |i| k * 64 + i))
    }

    /// The packed words, cell `i` at bit `i % 64` of word `i / 64`; unused bits are zero.
    pub fn words(&self) -> &[u64] {
        &self.bits[..self.len().div_ceil(64)]
    }

    pub(crate) fn clear(&mut self, width: usize, height: usize) {
        *self = Grid::new(width, height);
    }
}

/// The positions of the set bits of `word`, lowest first.
pub(crate) fn set_bits(mut word: u64) -> impl Iterator<Item = usize> {
    core::iter::from_fn(move || {
        (word != 0).then(|| {
            let i = word.trailing_zeros() as usize;
            word &= word - 1;
            i
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_get_and_count() {
        let mut g = Grid::new(32, 32);
        g.set_bit(0, true);
        g.set_bit(33, true);
        g.set_bit(1023, true);
        g.set_bit(1024, true); // past the end: ignored
        assert!(g.get(0, 0) && g.get(1, 1) && g.get(31, 31));
        assert!(!g.get(32, 0));
        assert_eq!(g.count_ones(), 3);
        assert_eq!(g.iter().filter(|&b| b).count(), 3);
        g.set_bit(33, false);
        assert_eq!(g.count_ones(), 2);
        assert_eq!(g.words().len(), 16);
    }

    #[test]
    fn ones_lists_the_set_cells_in_order() {
        let mut g = Grid::new(13, 11);
        for i in (0..g.len()).filter(|i| i % 7 == 3 || i % 64 == 63) {
            g.set_bit(i, true);
        }
        let want: heapless::Vec<usize, 64> = (0..g.len()).filter(|&i| g.bit(i)).collect();
        let got: heapless::Vec<usize, 64> = g.ones().collect();
        assert_eq!(got, want);
        assert_eq!(Grid::new(32, 32).ones().count(), 0);
    }
}
