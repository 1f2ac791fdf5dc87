//! Frame → binary grid, in one streaming pass that is bit-identical to OpenCV (the formulas
//! are in `docs/preprocessing.md`).
//!
//! For each row of the region of interest, [`Preprocessor::process`]:
//!
//! 1. converts the source rows the blur needs into a ring of `k` RGB rows ([`color::yuv_to_rgb`]
//!    for YUYV; a copy or channel swap for RGB / BGR);
//! 2. blurs vertically into a row of `u16` sums, then horizontally ([`blur`]);
//! 3. converts each pixel to HSV ([`color::rgb_to_hsv`]) and runs every colour tree on it;
//! 4. feeds the mask row to each colour's area accumulator (`area`), which emits a grid row of
//!    [`Grid`] bits (`cell > threshold`) as soon as its last source row has been seen.
//!
//! No full-frame intermediate exists: the state is a few rows of the region's width, sized by
//! the const generic `MAX_W`.

mod area;
pub mod blur;
pub mod color;
pub(crate) mod grid;
mod rows;

use core::fmt;

pub use blur::Blur;
pub use grid::{Grid, MAX_GRID_SIDE};

use crate::frame::{Frame, PixelFormat};
use crate::tree::Tree;
use area::Span;

/// A rectangle of the frame, in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Roi {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

/// Preprocessing settings: the same values must be used when recording data, training and
/// driving (model files carry them).
///
/// The region of interest is cut out first and then treated as the whole image: the blur
/// reflects at the region's border, as `cv2.GaussianBlur(frame[y:y+h, x:x+w].copy(), ...)` does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct Config {
    /// Gaussian blur before HSV conversion (default k = 5).
    pub blur: Blur,
    /// A grid cell is 1 when its 8-bit area mean is greater than this (default 127).
    pub threshold: u8,
    /// Grid cells per row (default 32, at most [`MAX_GRID_SIDE`]).
    pub grid_width: usize,
    /// Grid rows (default 32, at most [`MAX_GRID_SIDE`]).
    pub grid_height: usize,
    /// Part of the frame to use (default: all of it).
    pub roi: Option<Roi>,
}

impl Default for Config {
    fn default() -> Config {
        Config::new()
    }
}

impl Config {
    /// The defaults: blur 5, threshold 127, 32x32 grid, whole frame.
    pub const fn new() -> Config {
        Config {
            blur: Blur::K5,
            threshold: 127,
            grid_width: 32,
            grid_height: 32,
            roi: None,
        }
    }

    /// With another blur.
    pub const fn with_blur(mut self, blur: Blur) -> Config {
        self.blur = blur;
        self
    }

    /// With another binarisation threshold.
    pub const fn with_threshold(mut self, threshold: u8) -> Config {
        self.threshold = threshold;
        self
    }

    /// With another grid size.
    pub const fn with_grid(mut self, width: usize, height: usize) -> Config {
        self.grid_width = width;
        self.grid_height = height;
        self
    }

    /// With a region of interest.
    pub const fn with_roi(mut self, roi: Option<Roi>) -> Config {
        self.roi = roi;
        self
    }
}

/// Why a frame could not be preprocessed with the given settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum PreprocessError {
    /// The blur kernel is larger than the preprocessor's `MAX_K`.
    BlurTooLarge {
        /// Kernel size asked for.
        kernel: usize,
        /// `MAX_K` of this preprocessor.
        max: usize,
    },
    /// One grid cell of the region, with the blur's border, is wider than the preprocessor's
    /// rows (`MAX_W`); a region up to `MAX_W` wide always fits.
    TooWide {
        /// Pixels the widest cell needs, border included.
        width: usize,
        /// `MAX_W` of this preprocessor.
        max: usize,
    },
    /// The region is more than 65,535 pixels wide or high.
    TooLarge {
        /// Region width.
        width: usize,
        /// Region height.
        height: usize,
    },
    /// The region is no larger than the blur radius in one dimension.
    TooSmallForBlur {
        /// Region width.
        width: usize,
        /// Region height.
        height: usize,
        /// Kernel size.
        kernel: usize,
    },
    /// A grid side is zero or above [`MAX_GRID_SIDE`].
    BadGrid {
        /// Cells per row asked for.
        width: usize,
        /// Rows asked for.
        height: usize,
    },
    /// The region is smaller than the grid (area downsampling only shrinks).
    SmallerThanGrid {
        /// Region width.
        width: usize,
        /// Region height.
        height: usize,
    },
    /// The region of interest is empty or reaches outside the frame.
    RoiOutsideFrame {
        /// The region asked for.
        roi: Roi,
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
    /// No colour tree was given.
    NoTrees,
    /// More trees than the preprocessor's `MAX_COLORS`.
    TooManyTrees {
        /// Trees given.
        given: usize,
        /// `MAX_COLORS`.
        max: usize,
    },
}

impl fmt::Display for PreprocessError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PreprocessError::TooWide { width, max } => write!(
                f,
                "a grid cell needs {width} pixels with the blur's border, more than this \
                 preprocessor's rows of {max} (use more grid columns or a narrower region)"
            ),
            PreprocessError::TooLarge { width, height } => write!(
                f,
                "a {width}x{height} region exceeds 65535 pixels on a side"
            ),
            PreprocessError::TooSmallForBlur {
                width,
                height,
                kernel,
            } => write!(
                f,
                "a {width}x{height} image is too small for a {kernel}x{kernel} blur"
            ),
            PreprocessError::BlurTooLarge { kernel, max } => write!(
                f,
                "a {kernel}x{kernel} blur exceeds this preprocessor's maximum kernel of {max}"
            ),
            PreprocessError::BadGrid { width, height } => write!(
                f,
                "grid {width}x{height} is invalid (each side 1..={MAX_GRID_SIDE})"
            ),
            PreprocessError::SmallerThanGrid { width, height } => {
                write!(f, "a {width}x{height} image is smaller than the grid")
            }
            PreprocessError::RoiOutsideFrame { roi, width, height } => write!(
                f,
                "region {}x{} at ({}, {}) is empty or outside the {width}x{height} frame",
                roi.width, roi.height, roi.x, roi.y
            ),
            PreprocessError::NoTrees => write!(f, "no colour tree given"),
            PreprocessError::TooManyTrees { given, max } => {
                write!(
                    f,
                    "{given} colour trees given, this preprocessor holds at most {max}"
                )
            }
        }
    }
}

impl core::error::Error for PreprocessError {}

/// Per-colour accumulator state.
#[derive(Clone, Copy)]
struct Accumulator {
    /// Integer path: line pixels per cell of the current band. Float path: unused.
    counts: [u32; MAX_GRID_SIDE],
    /// Float path: OpenCV's running `sum` per cell of the current grid row.
    sums: [f32; MAX_GRID_SIDE],
    grid: Grid,
    line_pixels: u32,
}

impl Accumulator {
    const fn new() -> Accumulator {
        Accumulator {
            counts: [0; MAX_GRID_SIDE],
            sums: [0.0; MAX_GRID_SIDE],
            grid: Grid::new(32, 32),
            line_pixels: 0,
        }
    }
}

/// The geometry of one frame's downsampling.
#[derive(Clone, Copy)]
struct Plan {
    width: usize,
    height: usize,
    grid_w: usize,
    grid_h: usize,
    /// `Some((block_w, block_h, 1 / area))` when OpenCV takes its integer path.
    integer: Option<(usize, usize, f32)>,
    xs: [Span; MAX_GRID_SIDE],
    ys: [Span; MAX_GRID_SIDE],
    /// Pixels the widest cell reads along a row.
    widest_cell: usize,
}

impl Plan {
    /// The strip that starts at cell `c0`: as many cells as fit in `capacity` pixels with the
    /// blur's border of `r`; `own` is the first pixel not counted by the strips before it.
    /// At least one cell, which `process` has checked fits.
    ///
    /// A strip of a region wider than `capacity` loads exactly `capacity` pixels, moving its
    /// window inwards at the region's right edge: the row kernels then always run over the same
    /// full width, which their vector loops divide without a scalar remainder when `capacity`
    /// is a multiple of 32 (ragged strips of 60 pixels took 3x the instructions of whole rows).
    fn strip(&self, c0: usize, r: usize, capacity: usize, own: usize) -> Strip {
        let x0 = self.xs[c0].first();
        let lo = x0.saturating_sub(r);
        let hi = |c1: usize| (self.xs[c1 - 1].last() + 1 + r).min(self.width);
        let mut c1 = c0 + 1;
        while c1 < self.grid_w && hi(c1 + 1) - lo <= capacity {
            c1 += 1;
        }
        let (from, to) = if self.width <= capacity {
            (0, self.width)
        } else {
            let from = lo.min(self.width - capacity);
            (from, from + capacity)
        };
        Strip {
            cells: (c0, c1),
            x0,
            x1: self.xs[c1 - 1].last() + 1,
            from,
            to,
            own: own.max(x0),
        }
    }
}

/// One vertical strip of the region (`Preprocessor`'s "strips"), in region pixels.
#[derive(Clone, Copy)]
struct Strip {
    /// Grid columns `c0..c1`.
    cells: (usize, usize),
    /// The pixels those cells read: `x0..x1`.
    x0: usize,
    x1: usize,
    /// The pixels loaded, blurred and classified: `x0..x1`, the blur's border within the
    /// region, and more up to the preprocessor's capacity.
    from: usize,
    to: usize,
    /// The first pixel whose line pixels this strip counts (a cell boundary inside a pixel is
    /// read by the strips on both sides).
    own: usize,
}

/// Streaming preprocessor whose row buffers hold `MAX_W` pixels, with up to `MAX_COLORS` colour
/// trees evaluated per pixel and blur kernels up to `MAX_K` (1, 3, 5 or 7; the ring holds
/// `MAX_K` rows, so firmware that only blurs with k = 5 saves `6 * MAX_W` bytes).
///
/// A region up to `MAX_W` wide is processed in one pass over its rows. A wider one is processed
/// in vertical strips of whole grid cells, each with the blur's border of `k / 2` pixels on
/// both sides, one after the other; the grid is the same bit for bit, since every cell still
/// sees exactly its own pixels, blurred from the same neighbours, summed in the same order. The
/// strips re-read the border pixels (4 of every `MAX_W - 4` with k = 5) and the frame once per
/// strip. So `MAX_W` only has to hold one grid cell and its border: 24 pixels for a 640x480
/// frame on a 32x32 grid. [`PreprocessError::TooWide`] says when it does not.
///
/// Memory: about `(16 + 3 * MAX_K + MAX_COLORS) * MAX_W + 1.1 KiB * MAX_COLORS + 2.1 KiB`
/// bytes, all inside the value (no allocation), so it can live in a `static`.
/// `Preprocessor::<640, 1>` is about 27 KiB, `Preprocessor::<64, 1, 5>` 5,224 bytes.
pub struct Preprocessor<
    const MAX_W: usize = 640,
    const MAX_COLORS: usize = 4,
    const MAX_K: usize = 7,
> {
    /// The last `k` source rows as planar RGB; a slot's planes are packed at stride `w`, the
    /// region's width, so the blur's vertical pass reads only what a row holds.
    ring: [[[u8; MAX_W]; 3]; MAX_K],
    /// Vertical blur sums of the three channels, packed as the ring's slots.
    vsum: [[u16; MAX_W]; 3],
    /// The blurred row, planar RGB.
    rgb: [[u8; MAX_W]; 3],
    /// The row's H, S and V planes.
    hsv: [[u8; MAX_W]; 3],
    /// `max - min` of each pixel.
    range: [u8; MAX_W],
    /// One tree's verdict for the row (0 / 0xFF) and scratch for its paths.
    line: [u8; MAX_W],
    scratch: [u8; MAX_W],
    /// Bit `c` set where colour `c`'s tree says line.
    mask: [u8; MAX_W],
    plan: Plan,
    acc: [Accumulator; MAX_COLORS],
    /// Integer path with bands of at most 255 rows: line pixels per column of the current band,
    /// per colour (summed into cells once per band instead of once per row).
    columns: [[u8; MAX_W]; MAX_COLORS],
    colors: usize,
    /// Whether the row pass may run its AVX2 build (`set_avx2`).
    avx2_allowed: bool,
}

/// The result of one frame: a grid and a line-pixel count per colour tree, in the order given.
pub struct Processed<'p> {
    acc: &'p [Accumulator],
}

/// The line pixels per colour; the grids have their own `Format`.
#[cfg(feature = "defmt")]
impl defmt::Format for Processed<'_> {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(f, "{=usize} colours, line pixels", self.len());
        for i in 0..self.len() {
            defmt::write!(f, " {=u32}", self.line_pixels(i));
        }
    }
}

impl Processed<'_> {
    /// Number of colours processed.
    pub fn len(&self) -> usize {
        self.acc.len()
    }

    /// Whether no colour was processed (never true for a successful call).
    pub fn is_empty(&self) -> bool {
        self.acc.is_empty()
    }

    /// The grid of colour `i` (the `i`-th tree given), if there is one.
    pub fn grid(&self, i: usize) -> Option<&Grid> {
        self.acc.get(i).map(|a| &a.grid)
    }

    /// Line pixels of colour `i` in the region, at full resolution.
    pub fn line_pixels(&self, i: usize) -> u32 {
        self.acc.get(i).map_or(0, |a| a.line_pixels)
    }

    /// Line-pixel counts of all colours, for [`ColorSelector::select`](crate::tree::ColorSelector::select).
    pub fn line_pixel_counts<const N: usize>(&self) -> [u32; N] {
        core::array::from_fn(|i| self.line_pixels(i))
    }
}

impl<const MAX_W: usize, const MAX_COLORS: usize, const MAX_K: usize> Default
    for Preprocessor<MAX_W, MAX_COLORS, MAX_K>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<const MAX_W: usize, const MAX_COLORS: usize, const MAX_K: usize>
    Preprocessor<MAX_W, MAX_COLORS, MAX_K>
{
    const CAPACITY_OK: () = assert!(
        MAX_W >= 1
            && MAX_W <= u16::MAX as usize
            && MAX_COLORS >= 1
            && MAX_COLORS <= 8
            && matches!(MAX_K, 1 | 3 | 5 | 7),
        "MAX_W must be 1..=65535, MAX_COLORS 1..=8 (one mask bit per colour), MAX_K 1, 3, 5 or 7"
    );

    /// A preprocessor in its initial state; `const`, so it can initialise a `static`.
    pub const fn new() -> Self {
        let () = Self::CAPACITY_OK;
        Preprocessor {
            ring: [[[0; MAX_W]; 3]; MAX_K],
            vsum: [[0; MAX_W]; 3],
            rgb: [[0; MAX_W]; 3],
            hsv: [[0; MAX_W]; 3],
            range: [0; MAX_W],
            line: [0; MAX_W],
            scratch: [0; MAX_W],
            mask: [0; MAX_W],
            plan: Plan {
                width: 0,
                height: 0,
                grid_w: 0,
                grid_h: 0,
                integer: None,
                xs: [Span::ZERO; MAX_GRID_SIDE],
                ys: [Span::ZERO; MAX_GRID_SIDE],
                widest_cell: 0,
            },
            acc: [Accumulator::new(); MAX_COLORS],
            columns: [[0; MAX_W]; MAX_COLORS],
            colors: 0,
            avx2_allowed: true,
        }
    }

    /// Allows (the default) or forbids the AVX2 build of the row pass. Both builds compute the
    /// same grids bit for bit; the tests and benchmarks run each in turn.
    pub fn set_avx2(&mut self, allowed: bool) {
        self.avx2_allowed = allowed;
    }

    /// Whether [`process`](Self::process) runs the AVX2 build here: allowed, and the CPU has
    /// AVX2 (detected at run time, without std).
    pub fn runs_avx2(&self) -> bool {
        self.avx2_allowed && crate::cpu::avx2()
    }

    /// Runs the whole preprocessing of `frame` with every tree in `trees` (one grid per tree).
    pub fn process(
        &mut self,
        frame: &Frame<'_>,
        trees: &[Tree],
        config: &Config,
    ) -> Result<Processed<'_>, PreprocessError> {
        let roi = self.check(frame, trees, config)?;
        self.plan_frame(roi.width, roi.height, config);
        let need = self.plan.widest_cell + 2 * config.blur.radius();
        if roi.width > MAX_W && need > MAX_W {
            return Err(PreprocessError::TooWide {
                width: need,
                max: MAX_W,
            });
        }
        self.colors = trees.len();
        for cols in &mut self.columns[..trees.len()] {
            cols.fill(0);
        }
        for acc in &mut self.acc[..trees.len()] {
            acc.counts = [0; MAX_GRID_SIDE];
            acc.sums = [0.0; MAX_GRID_SIDE];
            acc.grid.clear(config.grid_width, config.grid_height);
            acc.line_pixels = 0;
        }
        if self.runs_avx2() {
            #[cfg(target_arch = "x86_64")]
            avx2::row_pass(self, frame, roi, trees, config);
        } else {
            self.row_pass(frame, roi, trees, config);
        }
        Ok(Processed {
            acc: &self.acc[..self.colors],
        })
    }

    /// Every row of the region through load, blur, classification and downsampling, strip by
    /// strip. Always inlined, with everything it calls, so that `avx2::row_pass` compiles all
    /// of it for AVX2; the baseline build is the same code.
    #[inline(always)]
    fn row_pass(&mut self, frame: &Frame<'_>, roi: Roi, trees: &[Tree], config: &Config) {
        let k = config.blur.size();
        let r = config.blur.radius();
        let h = roi.height;
        let (mut c0, mut counted) = (0, 0);
        while c0 < self.plan.grid_w {
            let strip = self.plan.strip(c0, r, MAX_W, counted);
            let edges = [strip.from == 0, strip.to == roi.width];
            let mut loaded = 0;
            let mut cursor = [0usize; MAX_COLORS];
            for y in 0..h {
                while loaded <= (y + r).min(h - 1) {
                    self.load_row(frame, roi, loaded, loaded % k, &strip);
                    loaded += 1;
                }
                self.blur_row(y, h, strip.to - strip.from, edges, config.blur);
                self.classify_row(strip.to - strip.from, trees);
                for (c, cur) in cursor.iter_mut().enumerate().take(trees.len()) {
                    self.downsample_row(c, y, cur, config.threshold, &strip);
                }
            }
            (c0, counted) = (strip.cells.1, strip.x1);
        }
    }

    fn check(
        &self,
        frame: &Frame<'_>,
        trees: &[Tree],
        config: &Config,
    ) -> Result<Roi, PreprocessError> {
        let roi = config.roi.unwrap_or(Roi {
            x: 0,
            y: 0,
            width: frame.width(),
            height: frame.height(),
        });
        let outside = roi.width == 0
            || roi.height == 0
            || roi
                .x
                .checked_add(roi.width)
                .is_none_or(|e| e > frame.width())
            || roi
                .y
                .checked_add(roi.height)
                .is_none_or(|e| e > frame.height());
        if outside {
            return Err(PreprocessError::RoiOutsideFrame {
                roi,
                width: frame.width(),
                height: frame.height(),
            });
        }
        if roi.width > u16::MAX as usize || roi.height > u16::MAX as usize {
            return Err(PreprocessError::TooLarge {
                width: roi.width,
                height: roi.height,
            });
        }
        if config.blur.size() > MAX_K {
            return Err(PreprocessError::BlurTooLarge {
                kernel: config.blur.size(),
                max: MAX_K,
            });
        }
        let (gw, gh) = (config.grid_width, config.grid_height);
        if gw == 0 || gh == 0 || gw > MAX_GRID_SIDE || gh > MAX_GRID_SIDE {
            return Err(PreprocessError::BadGrid {
                width: gw,
                height: gh,
            });
        }
        let r = config.blur.radius();
        if roi.width <= r || roi.height <= r {
            return Err(PreprocessError::TooSmallForBlur {
                width: roi.width,
                height: roi.height,
                kernel: config.blur.size(),
            });
        }
        if roi.width < gw || roi.height < gh {
            return Err(PreprocessError::SmallerThanGrid {
                width: roi.width,
                height: roi.height,
            });
        }
        if trees.is_empty() {
            return Err(PreprocessError::NoTrees);
        }
        if trees.len() > MAX_COLORS {
            return Err(PreprocessError::TooManyTrees {
                given: trees.len(),
                max: MAX_COLORS,
            });
        }
        Ok(roi)
    }

    fn plan_frame(&mut self, width: usize, height: usize, config: &Config) {
        let (gw, gh) = (config.grid_width, config.grid_height);
        let p = &mut self.plan;
        if p.width == width && p.height == height && p.grid_w == gw && p.grid_h == gh {
            return;
        }
        p.width = width;
        p.height = height;
        p.grid_w = gw;
        p.grid_h = gh;
        p.integer = if area::is_integer_ratio(width, gw) && area::is_integer_ratio(height, gh) {
            let (bw, bh) = (width / gw, height / gh);
            Some((bw, bh, 1.0f32 / (bw * bh) as f32))
        } else {
            None
        };
        area::spans(width, gw, &mut p.xs);
        area::spans(height, gh, &mut p.ys);
        p.widest_cell = p.xs[..gw]
            .iter()
            .map(|s| s.last() + 1 - s.first())
            .max()
            .unwrap_or(0);
    }

    /// Converts the strip's pixels of region row `y` into ring slot `slot` as planar RGB.
    #[inline(always)]
    fn load_row(&mut self, frame: &Frame<'_>, roi: Roi, y: usize, slot: usize, strip: &Strip) {
        let Some(src) = frame.row(roi.y + y) else {
            return;
        };
        let (x, w) = (roi.x + strip.from, strip.to - strip.from);
        // The slot's three planes are packed at stride `w` (see `blur_row`).
        let (r, rest) = self.ring[slot].as_flattened_mut().split_at_mut(w);
        let (g, rest) = rest.split_at_mut(w);
        let planes = [r, g, &mut rest[..w]];
        match frame.format() {
            PixelFormat::Rgb888 => rows::interleaved_to_planar(&src[x * 3..], [0, 1, 2], planes),
            PixelFormat::Bgr888 => rows::interleaved_to_planar(&src[x * 3..], [2, 1, 0], planes),
            PixelFormat::Yuyv422 => {
                // The HSV planes are free until the row is classified: use them as scratch.
                let [s0, s1, s2] = &mut self.hsv;
                let scratch = [&mut s0[..w], &mut s1[..w], &mut s2[..w]];
                rows::yuyv_to_planar(&src[(x / 2) * 4..], x % 2 == 1, planes, scratch)
            }
        }
    }

    /// Blurs region row `y` of the `w` loaded pixels from the ring into `self.rgb`; `edges`
    /// says which ends of the loaded pixels are the region's (the `r` pixels next to the other
    /// ends are not blurred, and not used).
    #[inline(always)]
    fn blur_row(&mut self, y: usize, h: usize, w: usize, edges: [bool; 2], blur: Blur) {
        let k = blur.size();
        let r = blur.radius();
        if k == 1 {
            let slot = self.ring[0].as_flattened();
            for (c, out) in self.rgb.iter_mut().enumerate() {
                out[..w].copy_from_slice(&slot[c * w..(c + 1) * w]);
            }
            return;
        }
        // A slot's three planes are packed at stride `w`, so one vertical pass covers them
        // all (3w values, whatever `MAX_W` is), then a horizontal pass per channel.
        let span = 3 * w;
        let row = |i: usize| {
            let src = blur::reflect101(y as isize + i as isize - r as isize, h);
            &self.ring[src % k].as_flattened()[..span]
        };
        let vsum = &mut self.vsum.as_flattened_mut()[..span];
        // Constant weights, so the compiler turns the products into shifts and adds. The
        // sums stay below 2^16 for k <= 5 (255 * 16 * 16), so those run in u16 lanes.
        match blur {
            Blur::K3 => rows::vertical_sum(core::array::from_fn(row), [1, 2, 1], vsum),
            Blur::K5 => rows::vertical_sum(core::array::from_fn(row), [1, 4, 6, 4, 1], vsum),
            Blur::K7 => {
                rows::vertical_sum(core::array::from_fn(row), [4, 14, 28, 36, 28, 14, 4], vsum)
            }
            Blur::None => {}
        }
        let vsum = &self.vsum.as_flattened()[..span];
        for (vsum, out) in vsum.chunks_exact(w).zip(&mut self.rgb) {
            let out = &mut out[..w];
            match blur {
                Blur::K3 => rows::horizontal_blur::<u16, 3>(vsum, [1, 2, 1], 4, edges, out),
                Blur::K5 => rows::horizontal_blur::<u16, 5>(vsum, [1, 4, 6, 4, 1], 8, edges, out),
                Blur::K7 => rows::horizontal_blur::<u32, 7>(
                    vsum,
                    [4, 14, 28, 36, 28, 14, 4],
                    14,
                    edges,
                    out,
                ),
                Blur::None => {}
            }
        }
    }

    /// Runs every tree on the `w` blurred pixels; bit `c` of `mask[x]` is colour `c`'s verdict.
    /// Hue and saturation are only computed when some tree reads them.
    #[inline(always)]
    fn classify_row(&mut self, w: usize, trees: &[Tree]) {
        let uses = |c| trees.iter().any(|t| t.uses_channel(c));
        let [r, g, b] = &self.rgb;
        let rgb = [&r[..w], &g[..w], &b[..w]];
        let [hp, sp, vp] = &mut self.hsv;
        if uses(1) {
            rows::value_range_saturation(rgb, &mut vp[..w], &mut self.range[..w], &mut sp[..w]);
        } else {
            rows::value_and_range(rgb, &mut vp[..w], &mut self.range[..w]);
        }
        if uses(0) {
            rows::hue(rgb, &vp[..w], &self.range[..w], &mut hp[..w]);
        }
        let hsv = [&hp[..w], &sp[..w], &vp[..w]];
        self.mask[..w].fill(0);
        for (c, t) in trees.iter().enumerate() {
            rows::tree_row(t, hsv, &mut self.line[..w], &mut self.scratch[..w]);
            let bit = 1u8 << c;
            for (m, &l) in self.mask[..w].iter_mut().zip(&self.line[..w]) {
                *m |= l & bit;
            }
        }
    }

    /// Adds the strip's mask row `y` to colour `c`'s accumulator, emitting finished cells.
    #[inline(always)]
    fn downsample_row(
        &mut self,
        c: usize,
        y: usize,
        cursor: &mut usize,
        threshold: u8,
        strip: &Strip,
    ) {
        let p = &self.plan;
        let bit = 1u8 << c;
        let (c0, c1) = strip.cells;
        let x0 = strip.x0;
        // `row[i]` is region pixel `x0 + i`.
        let row = &self.mask[x0 - strip.from..strip.x1 - strip.from];
        let acc = &mut self.acc[c];
        let on = |x: usize| row.get(x - x0).is_some_and(|&m| m & bit != 0);
        let count = |a: usize, b: usize| -> u32 {
            row[a - x0..b - x0]
                .iter()
                .map(|&m| ((m >> c) & 1) as u32)
                .sum()
        };
        if let Some((bw, bh, inv_area)) = p.integer {
            // Cells partition the pixels here: the strip is `c0 * bw..c1 * bw`.
            let columns = &mut self.columns[c][..row.len()];
            if bh <= u8::MAX as usize {
                for (n, &m) in columns.iter_mut().zip(row) {
                    *n += (m >> c) & 1;
                }
            } else {
                for (dx, n) in acc.counts.iter_mut().enumerate().take(c1).skip(c0) {
                    *n += count(dx * bw, dx * bw + bw);
                }
            }
            if (y + 1).is_multiple_of(bh) {
                let counts = &mut acc.counts[c0..c1];
                if bh <= u8::MAX as usize {
                    for (n, block) in counts.iter_mut().zip(columns.chunks_exact(bw)) {
                        *n = block.iter().map(|&k| k as u32).sum();
                    }
                    columns.fill(0);
                }
                acc.line_pixels += counts.iter().sum::<u32>();
                let dy = y / bh;
                for (dx, &n) in counts.iter().enumerate() {
                    let v = area::round_to_u8((255 * n) as f32 * inv_area);
                    acc.grid.set_bit(dy * p.grid_w + c0 + dx, v > threshold);
                }
                counts.fill(0);
            }
            return;
        }
        // Float path: OpenCV's row sum per cell, then `sum += beta * buf` per (cell row, weight).
        let any = count(x0, strip.x1);
        acc.line_pixels += if strip.own == x0 {
            any
        } else {
            count(strip.own, strip.x1)
        };
        let mut buf = [0.0f32; MAX_GRID_SIDE];
        if any > 0 {
            for (b, s) in buf[c0..c1].iter_mut().zip(&p.xs[c0..c1]) {
                let left = s.has_left() && on(s.start as usize - 1);
                let right = s.has_right() && on(s.end as usize);
                *b = area::row_sum(s, left, count(s.start as usize, s.end as usize), right);
            }
        }
        while *cursor < p.grid_h {
            let dy = *cursor;
            let span = &p.ys[dy];
            let Some(beta) = span.weight(y) else { break };
            for (s, &b) in acc.sums[c0..c1].iter_mut().zip(&buf[c0..c1]) {
                *s += beta * b;
            }
            if y < span.last() {
                break;
            }
            for dx in c0..c1 {
                let v = area::round_to_u8(acc.sums[dx]);
                acc.grid.set_bit(dy * p.grid_w + dx, v > threshold);
            }
            acc.sums[c0..c1].fill(0.0);
            *cursor += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tree::{Channel, Node};

    /// Recovers the 8-bit area values of a 0/255 mask through the public API: cell `i` is the
    /// smallest threshold at which its bit turns off.
    fn cell_values(mask: &[u8], w: usize, h: usize, gw: usize, gh: usize) -> std::vec::Vec<u8> {
        let rgb: std::vec::Vec<u8> = mask.iter().flat_map(|&m| [m, m, m]).collect();
        let frame = Frame::new(&rgb, w, h, PixelFormat::Rgb888).unwrap();
        let bright = Tree::new(
            "bright",
            &[
                Node::Split {
                    channel: Channel::V,
                    le: 127,
                    left: 1,
                    right: 2,
                },
                Node::Leaf(false),
                Node::Leaf(true),
            ],
        )
        .unwrap();
        let mut pre: Preprocessor<16, 1> = Preprocessor::new();
        let mut values = std::vec![255u8; gw * gh];
        for t in (0..=254u8).rev() {
            let cfg = Config::new()
                .with_blur(Blur::None)
                .with_grid(gw, gh)
                .with_threshold(t);
            let out = pre
                .process(&frame, core::slice::from_ref(&bright), &cfg)
                .unwrap();
            for (i, v) in values.iter_mut().enumerate() {
                if !out.grid(0).unwrap().bit(i) {
                    *v = t;
                }
            }
        }
        values
    }

    // Test vectors printed by OpenCV 5.1: `cv2.resize(mask, (2, 2), interpolation=cv2.INTER_AREA)`.
    #[rustfmt::skip]
    const TIES_10X4: [u8; 40] = [
        255, 255, 255, 0, 0, 255, 0, 0, 0, 0,
        0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        255, 255, 255, 255, 255, 255, 255, 255, 255, 255,
        0, 0, 0, 0, 0, 255, 255, 0, 0, 0,
    ];
    #[rustfmt::skip]
    const FRACTIONAL_7X3: [u8; 21] = [
        255, 255, 255, 0, 0, 0, 0,
        0, 255, 0, 0, 0, 0, 0,
        0, 0, 0, 0, 0, 255, 255,
    ];

    #[test]
    fn integer_ratio_ties_round_half_to_even_like_opencv() {
        // Blocks of 10 pixels with 3, 1, 5 and 7 set: 76.5, 25.5, 127.5, 178.5.
        assert_eq!(cell_values(&TIES_10X4, 10, 4, 2, 2), [76, 26, 128, 178]);
    }

    #[test]
    fn fractional_ratio_uses_opencv_weights() {
        assert_eq!(cell_values(&FRACTIONAL_7X3, 7, 3, 2, 2), [170, 0, 24, 97]);
    }
}

/// The row pass compiled for AVX2 (256-bit integer lanes: twice SSE2's width, and the 32-bit
/// multiplies and byte shuffles that the exact YUYV conversion, saturation and
/// de-interleaving need). Measured in `tests/benches/preprocess.rs`; see `BENCHMARKS.md`.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::{Config, Frame, Preprocessor, Roi, Tree};

    pub(super) fn row_pass<const W: usize, const C: usize, const K: usize>(
        p: &mut Preprocessor<W, C, K>,
        frame: &Frame<'_>,
        roi: Roi,
        trees: &[Tree],
        config: &Config,
    ) {
        // SAFETY: `process` calls this only where `runs_avx2` found AVX2 on this CPU.
        unsafe { with_avx2(p, frame, roi, trees, config) }
    }

    #[target_feature(enable = "avx2")]
    fn with_avx2<const W: usize, const C: usize, const K: usize>(
        p: &mut Preprocessor<W, C, K>,
        frame: &Frame<'_>,
        roi: Roi,
        trees: &[Tree],
        config: &Config,
    ) {
        p.row_pass(frame, roi, trees, config);
    }
}
