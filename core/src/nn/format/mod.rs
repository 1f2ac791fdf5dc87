//! The `.tgm` model file (`docs/model-format.md`): one self-describing little-endian binary,
//! read without copying.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `TGMODEL\0` |
//! | 8 | 2 | format version (1) |
//! | 10 | 1 | precision: 0 = f32, 1 = int8 |
//! | 11 | 1 | number of layers L (at most [`MAX_LAYERS`]) |
//! | 12 | 4 | total file length, including the trailing CRC |
//! | 16 | 4 | input rows, input columns (u16 each; the grid is 1 x 1024) |
//! | 20 | 4 | preprocessing: grid width, grid height, blur kernel size, binarise threshold (u8 each) |
//! | 24 | 32 | colour-tree name, UTF-8, zero-padded |
//! | 56 | 2 | provenance length P; then 2 reserved bytes |
//! | 60 | 8 | region of interest x, y, width, height (u16 each; all zero = the whole frame); version 2 only |
//! | 68 | P | provenance, UTF-8 (source file, training-data hash, ...), zero-padded to 4 bytes (at 60 in version 1) |
//! | | 24 L | layer records: kind u8, activation u8, 2 reserved, three u32 sizes, weights offset u32, weights length u32 |
//! | | | weights: f32 arrays at 4-byte-aligned offsets |
//! | end - 4 | 4 | CRC-32 (IEEE) of every preceding byte |
//!
//! Layer kinds and sizes: 1 = Dense (inputs, outputs), weights `[inputs][outputs]` then bias
//! `[outputs]`; 2 = Conv1d (kernel, filters), weights `[kernel][filters]` then bias `[filters]`;
//! 3 = MaxPoolRows (pool), no weights; 4 = Flatten, no weights. Activation codes: 0 linear,
//! 1 relu, 2 softsign.
//!
//! In an int8 file (see [`quant`](super::quant)) the weights of a Dense or Conv1d with O outputs
//! and K kernel values are: input zero point i32, output zero point i32, output scale f32, the
//! zero point requantisation targets i32 (the pre-activation zero point for softsign, else the
//! output zero point); bias i32 x O; multiplier i32 x O; shift i32 x O; for softsign a 256-byte
//! table from the pre-activation int8 value (index `q + 128`) to the output int8 value; then the
//! int8 weights, zero-padded to 4 bytes. The input grid is quantised with scale 1/255 and zero
//! point -128 (0 → -128, 1 → 127), which is exact.
//!
//! Everything is checked by [`Model::parse`] before the model can be used: no engine ever reads
//! outside the buffer or sees inconsistent shapes, whatever the bytes. A parsed model also
//! guarantees what the engines' arithmetic relies on, on 32-bit targets as on 64-bit ones:
//!
//! - every dimension is at most [`MAX_DIM`] (a layer's sizes) or [`MAX_ELEMENTS`] (a tensor's),
//!   and every tensor holds at most [`MAX_ELEMENTS`] values, so scratch offsets and activation
//!   indices stay below 2^26;
//! - every layer's weight count and weights length fit in a `u32` (sizes are multiplied and
//!   added with overflow checks in `u32` on every target), so a weight index never overflows;
//! - every int8 bias is within [`max_int8_bias`] of its layer, so no `i32` accumulator of
//!   either int8 engine can overflow, and every int8 output scale is at most
//!   [`MAX_OUTPUT_SCALE`], so dequantised outputs are finite.
//!
//! A file that breaks one of these is refused with [`NnError::BadShape`],
//! [`NnError::BadWeights`] or [`NnError::BiasOutOfRange`].

//!
//! The reader ([`Model::parse`], in `read`) is what the robot runs; the writer ([`encode`], in
//! `write`) is what the converter uses. Both work on borrowed buffers, so neither needs an
//! allocator.

use crate::preprocess::{Config, Roi};

mod read;
mod write;

pub(crate) use read::read_i32;
pub use read::{Layer, Model, Quant};
pub use write::{Header, LayerSpec, QuantSpec, encode, encoded_len};

/// File magic.
pub const MAGIC: [u8; 8] = *b"TGMODEL\0";
/// Format version written. Version 1 files (no region of interest: the whole frame) are read too.
pub const VERSION: u16 = 2;
/// Most layers a model may have.
pub const MAX_LAYERS: usize = 16;
/// Bytes before the provenance text (version 2; version 1 has no region and 60).
pub const HEADER_LEN: usize = 68;
const HEADER_LEN_V1: usize = 60;
/// Bytes of one layer record.
pub const RECORD_LEN: usize = 24;
/// Largest size of any one dimension.
pub const MAX_DIM: usize = 1 << 16;
/// Largest number of values in one activation tensor.
pub const MAX_ELEMENTS: usize = 1 << 22;

/// Largest `|(x - z) w|` one int8 multiply-accumulate adds: activations and zero points are int8
/// (`|x - z| <= 255`) and so are weights (`|w| <= 128`).
pub const MAX_INT8_PRODUCT: u32 = 255 * 128;

/// Largest `|bias|` an int8 layer that sums `terms` products into each output may have (Dense:
/// its inputs; Conv1d: its kernel), so that its `i32` accumulator provably cannot overflow:
/// `i32::MAX - terms * MAX_INT8_PRODUCT`. (The int32 bias is part of the int8 scheme of
/// `docs/networks.md`; the converter computes it as `bias / (input_scale * weight_scale)`.)
///
/// Why this suffices: every int8 sum, in either engine, starts from the bias and adds products
/// `(x - z) w` of one output's terms, each at most [`MAX_INT8_PRODUCT`] in magnitude. The fast
/// engine regroups them (per-pattern weight sums `S[q]` of the CNN head, the Flatten
/// accumulator), but each of its partial sums is still the bias plus the products of a subset of
/// the terms, and each `S[q]` or column sum is a sum of at most `terms` int8 weights. So every
/// intermediate value lies within `±(|bias| + terms * MAX_INT8_PRODUCT)`, inside
/// `±i32::MAX`. Requantisation saturates and adds only int8 zero points.
///
/// A layer has at most [`MAX_DIM`] terms, so the bound is never below
/// [`MIN_INT8_BIAS_LIMIT`] = 2^23 - 1; for the paper's 1024-input layers it is 2,114,060,287.
/// [`Model::parse`] refuses a larger bias with [`NnError::BiasOutOfRange`].
pub const fn max_int8_bias(terms: usize) -> u32 {
    let sum = terms as u64 * MAX_INT8_PRODUCT as u64;
    (i32::MAX as u64).saturating_sub(sum) as u32
}

/// Largest int8 output scale: outputs are dequantised as `scale * (q - zero_point)` with
/// `|q - zero_point| <= 255`, which stays finite for scales up to `f32::MAX / 256`.
pub const MAX_OUTPUT_SCALE: f32 = f32::MAX / 256.0;

/// [`max_int8_bias`] of the largest layer the format allows ([`MAX_DIM`] terms): 2^23 - 1.
pub const MIN_INT8_BIAS_LIMIT: u32 = max_int8_bias(MAX_DIM);
const _: () = assert!(MIN_INT8_BIAS_LIMIT == (1 << 23) - 1);

const PRECISION_F32: u8 = 0;
const PRECISION_INT8: u8 = 1;
/// Zero point of the quantised input grid (0 → -128, 1 → 127, scale 1/255).
pub const INPUT_ZERO_POINT: i32 = -128;

/// The preprocessing a model was trained with; a pipeline with other settings is refused by
/// [`Model::check_preprocess`]. The colour tree is deliberately not part of it: a tree is the
/// per-colour adapter, and the grid it produces is colour-free.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PreprocessSettings {
    /// Grid cells per row.
    pub grid_width: u8,
    /// Grid rows.
    pub grid_height: u8,
    /// Gaussian kernel size (1, 3, 5, 7).
    pub blur: u8,
    /// Binarisation threshold.
    pub threshold: u8,
    /// Region of interest (`None`: the whole frame). Each value must fit in a `u16` to be
    /// written to a file.
    pub roi: Option<Roi>,
}

impl PreprocessSettings {
    /// The settings of a pipeline configuration. Sizes beyond a byte saturate at 255: no
    /// model file can hold them, so they never match one.
    pub fn of(config: &Config) -> PreprocessSettings {
        let byte = |v: usize| u8::try_from(v).unwrap_or(u8::MAX);
        PreprocessSettings {
            grid_width: byte(config.grid_width),
            grid_height: byte(config.grid_height),
            blur: byte(config.blur.size()),
            threshold: config.threshold,
            roi: config.roi,
        }
    }
}

/// Which preprocessing setting differs between a model and a pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Setting {
    /// Grid size.
    Grid,
    /// Blur kernel size.
    Blur,
    /// Binarisation threshold.
    Threshold,
    /// Region of interest.
    Roi,
}

impl Setting {
    /// The setting's name.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Grid => "grid",
            Setting::Blur => "blur",
            Setting::Threshold => "threshold",
            Setting::Roi => "region of interest",
        }
    }

    /// Writes this setting's value in `s`: `32x32`, `5`, `127`, `x,y,w,h` or `whole frame`.
    pub fn write_value(
        self,
        s: &PreprocessSettings,
        f: &mut impl core::fmt::Write,
    ) -> core::fmt::Result {
        match self {
            Setting::Grid => write!(f, "{}x{}", s.grid_width, s.grid_height),
            Setting::Blur => write!(f, "{}", s.blur),
            Setting::Threshold => write!(f, "{}", s.threshold),
            Setting::Roi => match s.roi {
                Some(r) => write!(f, "{},{},{},{}", r.x, r.y, r.width, r.height),
                None => f.write_str("whole frame"),
            },
        }
    }
}

/// CRC-32 (IEEE, as zlib and PNG).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(bytes);
    h.finalize()
}
