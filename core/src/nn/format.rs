//! The `.tgm` model file: one self-describing little-endian binary, read without copying.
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

use super::{Activation, LayerKind, NnError};
use crate::preprocess::{Config, Roi};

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

/// One validated layer, with its weights borrowed from the file.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Layer<'a> {
    /// What the layer computes.
    pub kind: LayerKind,
    /// Activation applied to its output.
    pub activation: Activation,
    /// Shape (rows, cols) it receives.
    pub input: (usize, usize),
    /// Shape (rows, cols) it produces.
    pub output: (usize, usize),
    kernel: &'a [u8],
    bias: &'a [u8],
    /// int8 layers only.
    quant: Option<Quant<'a>>,
}

/// The int8 parameters of a Dense or Conv1d layer, borrowed from the file.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Quant<'a> {
    /// Zero point of the layer's input.
    pub input_zero_point: i32,
    /// Zero point of the layer's output.
    pub output_zero_point: i32,
    /// Scale of the layer's output.
    pub output_scale: f32,
    /// Zero point of the requantised accumulator (before the softsign table, if any).
    pub requant_zero_point: i32,
    multiplier: &'a [u8],
    shift: &'a [u8],
    lut: &'a [u8],
}

impl Quant<'_> {
    /// Requantisation multiplier of output `o`.
    #[inline(always)]
    pub fn multiplier(&self, o: usize) -> i32 {
        read_i32(self.multiplier, o)
    }

    /// Requantisation shift of output `o`.
    #[inline(always)]
    pub fn shift(&self, o: usize) -> i32 {
        read_i32(self.shift, o)
    }

    /// The softsign table entry for pre-activation value `q` (identity without a table).
    #[inline(always)]
    pub fn lut(&self, q: i8) -> i8 {
        self.lut
            .get((q as i32 + 128) as usize)
            .map_or(q, |&v| v as i8)
    }
}

impl<'a> Layer<'a> {
    /// The int8 parameters (`None` in f32 models and for layers without weights).
    pub fn quant(&self) -> Option<&Quant<'a>> {
        self.quant.as_ref()
    }

    /// int8 kernel weight number `i`; 0 past the end.
    #[inline(always)]
    pub fn wq(&self, i: usize) -> i8 {
        self.kernel.get(i).map_or(0, |&v| v as i8)
    }

    /// int8 kernel row `i` of `len` values; empty past the end.
    #[inline(always)]
    pub(crate) fn kernel_row_i8(&self, i: usize, len: usize) -> &[u8] {
        slice(self.kernel, i, len)
    }

    /// int32 bias number `i`; 0 past the end.
    #[inline(always)]
    pub fn bq(&self, i: usize) -> i32 {
        read_i32(self.bias, i)
    }

    /// Kernel weight number `i` (layout per [`LayerKind`]); 0 past the end.
    #[inline(always)]
    pub fn w(&self, i: usize) -> f32 {
        read_f32(self.kernel, i)
    }

    /// Bias number `i`; 0 past the end.
    #[inline(always)]
    pub fn b(&self, i: usize) -> f32 {
        read_f32(self.bias, i)
    }

    /// Number of weights and biases (what Keras counts, after folding).
    pub fn parameters(&self) -> usize {
        match self.quant {
            Some(_) => self.kernel.len() + self.bias.len() / 4,
            None => (self.kernel.len() + self.bias.len()) / 4,
        }
    }

    /// Kernel row `i` of a Dense layer (its weights to every output) as raw little-endian bytes;
    /// empty past the end.
    #[inline(always)]
    pub(crate) fn kernel_row(&self, i: usize, len: usize) -> &[u8] {
        len.checked_mul(4)
            .map_or(&[][..], |bytes| slice(self.kernel, i, bytes))
    }
}

/// Bytes `i * len..(i + 1) * len` of `bytes`; empty past the end, including where the offsets
/// would not fit in a `usize` (a 32-bit target).
#[inline(always)]
fn slice(bytes: &[u8], i: usize, len: usize) -> &[u8] {
    i.checked_mul(len)
        .and_then(|start| bytes.get(start..start.checked_add(len)?))
        .unwrap_or(&[])
}

#[inline(always)]
pub(crate) fn read_i32(bytes: &[u8], i: usize) -> i32 {
    match slice(bytes, i, 4) {
        &[a, b, c, d] => i32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

#[inline(always)]
pub(crate) fn read_f32(bytes: &[u8], i: usize) -> f32 {
    match slice(bytes, i, 4) {
        &[a, b, c, d] => f32::from_le_bytes([a, b, c, d]),
        _ => 0.0,
    }
}

/// A parsed, validated model borrowing its file.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    layers: heapless::Vec<Layer<'a>, MAX_LAYERS>,
    int8: bool,
    input: (usize, usize),
    preprocess: PreprocessSettings,
    tree: &'a str,
    provenance: &'a str,
    len: usize,
}

fn u16_at(b: &[u8], at: usize) -> usize {
    u16::from_le_bytes([b[at], b[at + 1]]) as usize
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize
}

/// `a * b` for sizes read from a file, `None` past `u32::MAX`. Sizes are computed in `u32` with
/// overflow checks on every target, so a 64-bit host refuses exactly the files a 32-bit
/// microcontroller refuses, and no product wraps to a small, plausible length on either.
fn size_mul(a: usize, b: usize) -> Option<usize> {
    let p = u32::try_from(a).ok()?.checked_mul(u32::try_from(b).ok()?)?;
    usize::try_from(p).ok()
}

/// `a + b` for sizes read from a file, `None` past `u32::MAX` (see [`size_mul`]).
fn size_add(a: usize, b: usize) -> Option<usize> {
    let s = u32::try_from(a).ok()?.checked_add(u32::try_from(b).ok()?)?;
    usize::try_from(s).ok()
}

/// Bytes of a layer's weights: `(kernel + outputs) * 4` in an f32 file; in an int8 file the
/// four quantisation words, bias, multiplier and shift per output, the softsign table (`lut`
/// bytes) and the kernel padded to 4 bytes. `None` past `u32::MAX`.
fn weights_len(int8: bool, kernel: usize, outputs: usize, lut: usize) -> Option<usize> {
    if int8 {
        let padded = size_add(kernel, 3)? & !3;
        size_add(size_add(16 + lut, size_mul(12, outputs)?)?, padded)
    } else {
        size_mul(size_add(kernel, outputs)?, 4)
    }
}

impl<'a> Model<'a> {
    /// Checks every byte of `bytes` and returns the model, or the first problem found.
    pub fn parse(bytes: &'a [u8]) -> Result<Model<'a>, NnError> {
        let truncated = |needed| NnError::Truncated {
            needed,
            got: bytes.len(),
        };
        if bytes.len() < HEADER_LEN_V1 + 4 {
            return Err(truncated(HEADER_LEN_V1 + 4));
        }
        if bytes[..8] != MAGIC {
            return Err(NnError::BadMagic);
        }
        let version = u16_at(bytes, 8) as u16;
        let header_len = match version {
            1 => HEADER_LEN_V1,
            VERSION => HEADER_LEN,
            _ => return Err(NnError::UnsupportedVersion(version)),
        };
        if bytes.len() < header_len + 4 {
            return Err(truncated(header_len + 4));
        }
        let declared = u32_at(bytes, 12);
        if declared != bytes.len() {
            return if declared > bytes.len() {
                Err(truncated(declared))
            } else {
                Err(NnError::LengthMismatch {
                    declared,
                    actual: bytes.len(),
                })
            };
        }
        let body = &bytes[..bytes.len() - 4];
        let stored = u32_at(bytes, bytes.len() - 4) as u32;
        let computed = crc32(body);
        if stored != computed {
            return Err(NnError::ChecksumMismatch { stored, computed });
        }
        let int8 = match bytes[10] {
            PRECISION_F32 => false,
            PRECISION_INT8 => true,
            p => return Err(NnError::UnsupportedPrecision(p)),
        };
        let count = bytes[11] as usize;
        if count > MAX_LAYERS {
            return Err(NnError::TooManyLayers(count));
        }
        let input = (u16_at(bytes, 16), u16_at(bytes, 18));
        let roi = match version {
            1 => None,
            _ => match [60, 62, 64, 66].map(|at| u16_at(bytes, at)) {
                [_, _, 0, 0] => None,
                [x, y, width, height] => Some(Roi {
                    x,
                    y,
                    width,
                    height,
                }),
            },
        };
        let preprocess = PreprocessSettings {
            grid_width: bytes[20],
            grid_height: bytes[21],
            blur: bytes[22],
            threshold: bytes[23],
            roi,
        };
        let name = &bytes[24..56];
        let name_len = name.iter().position(|&c| c == 0).unwrap_or(name.len());
        let tree = core::str::from_utf8(&name[..name_len]).map_err(|_| NnError::BadText)?;
        let prov_len = u16_at(bytes, 56);
        let records = header_len + prov_len.next_multiple_of(4);
        let weights_start = records + count * RECORD_LEN;
        if weights_start > body.len() {
            return Err(truncated(weights_start + 4));
        }
        let provenance = core::str::from_utf8(&bytes[header_len..header_len + prov_len])
            .map_err(|_| NnError::BadText)?;
        if input.0 == 0
            || input.1 == 0
            || size_mul(input.0, input.1).is_none_or(|n| n > MAX_ELEMENTS)
        {
            return Err(NnError::BadShape { index: 0 });
        }
        let mut layers = heapless::Vec::new();
        let mut shape = input;
        for index in 0..count {
            let r = &bytes[records + index * RECORD_LEN..records + (index + 1) * RECORD_LEN];
            let activation = Activation::from_code(r[1]).ok_or(NnError::UnknownLayer { index })?;
            let (a, b) = (u32_at(r, 4), u32_at(r, 8));
            let (offset, wlen) = (u32_at(r, 16), u32_at(r, 20));
            let bad_shape = NnError::BadShape { index };
            if a > MAX_DIM || b > MAX_DIM {
                return Err(bad_shape);
            }
            let (kind, out, kernel_len, bias_len) = match r[0] {
                1 => {
                    if a != shape.1 || a == 0 || b == 0 {
                        return Err(bad_shape);
                    }
                    (
                        LayerKind::Dense {
                            inputs: a as u32,
                            outputs: b as u32,
                        },
                        (shape.0, b),
                        size_mul(a, b).ok_or(bad_shape)?,
                        b,
                    )
                }
                2 => {
                    if shape.0 != 1 || a == 0 || a > shape.1 || b == 0 {
                        return Err(bad_shape);
                    }
                    let kind = LayerKind::Conv1d {
                        kernel: a as u32,
                        filters: b as u32,
                    };
                    (
                        kind,
                        (b, shape.1 - a + 1),
                        size_mul(a, b).ok_or(bad_shape)?,
                        b,
                    )
                }
                3 => {
                    if a == 0 || a > shape.0 {
                        return Err(bad_shape);
                    }
                    (
                        LayerKind::MaxPoolRows { pool: a as u32 },
                        (shape.0 / a, shape.1),
                        0,
                        0,
                    )
                }
                4 => (
                    LayerKind::Flatten,
                    (1, size_mul(shape.0, shape.1).ok_or(bad_shape)?),
                    0,
                    0,
                ),
                _ => return Err(NnError::UnknownLayer { index }),
            };
            if size_mul(out.0, out.1).is_none_or(|n| n > MAX_ELEMENTS) {
                return Err(bad_shape);
            }
            let bad_weights = NnError::BadWeights { index };
            let lut_len = if activation == Activation::Softsign {
                256
            } else {
                0
            };
            let expected = match bias_len {
                0 => 0,
                o => weights_len(int8, kernel_len, o, lut_len).ok_or(bad_weights)?,
            };
            let inside = offset >= weights_start
                && offset % 4 == 0
                && offset.checked_add(wlen).is_some_and(|e| e <= body.len());
            if wlen != expected || (expected > 0 && !inside) {
                return Err(bad_weights);
            }
            let data = if expected > 0 {
                &body[offset..offset + wlen]
            } else {
                &[][..]
            };
            let (kernel, bias, quant) = if int8 && expected > 0 {
                let o = bias_len;
                let (head, rest) = data.split_at(16);
                let (bias, rest) = rest.split_at(4 * o);
                let (multiplier, rest) = rest.split_at(4 * o);
                let (shift, rest) = rest.split_at(4 * o);
                let (lut, rest) = rest.split_at(lut_len);
                let q = Quant {
                    input_zero_point: read_i32(head, 0),
                    output_zero_point: read_i32(head, 1),
                    output_scale: read_f32(head, 2),
                    requant_zero_point: read_i32(head, 3),
                    multiplier,
                    shift,
                    lut,
                };
                let sane = (-128..=127).contains(&q.input_zero_point)
                    && (-128..=127).contains(&q.output_zero_point)
                    && (-128..=127).contains(&q.requant_zero_point)
                    && q.output_scale > 0.0
                    && q.output_scale <= MAX_OUTPUT_SCALE
                    && (0..o).all(|i| q.multiplier(i) >= 0 && (-31..=30).contains(&q.shift(i)));
                if !sane {
                    return Err(bad_weights);
                }
                // Dense and Conv1d sum `a` products into each output: inputs, kernel values.
                let limit = max_int8_bias(a);
                if let Some(output) = (0..o).find(|&i| read_i32(bias, i).unsigned_abs() > limit) {
                    return Err(NnError::BiasOutOfRange { index, output });
                }
                (&rest[..kernel_len], bias, Some(q))
            } else {
                let (kernel, bias) = data.split_at(kernel_len * 4);
                (kernel, bias, None)
            };
            // At most MAX_LAYERS records are read (checked above).
            let _ = layers.push(Layer {
                kind,
                activation,
                input: shape,
                output: out,
                kernel,
                bias,
                quant,
            });
            shape = out;
        }
        if shape.0 != 1 {
            return Err(NnError::BadShape {
                index: count.saturating_sub(1),
            });
        }
        Ok(Model {
            layers,
            int8,
            input,
            preprocess,
            tree,
            provenance,
            len: bytes.len(),
        })
    }

    /// Whether the model is int8 (else f32).
    pub fn is_int8(&self) -> bool {
        self.int8
    }

    /// The layers in order.
    pub fn layers(&self) -> &[Layer<'a>] {
        &self.layers
    }

    /// Input values (the grid's cells).
    pub fn inputs(&self) -> usize {
        self.input.0 * self.input.1
    }

    /// Output values (2 for the paper's nets: linear, angular).
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(self.inputs(), |l| l.output.1)
    }

    /// The preprocessing the model was trained with.
    pub fn preprocess(&self) -> PreprocessSettings {
        self.preprocess
    }

    /// The colour tree's name the model was trained with ("" if not recorded).
    pub fn tree(&self) -> &'a str {
        self.tree
    }

    /// Free text: source file, training data hash, converter version.
    pub fn provenance(&self) -> &'a str {
        self.provenance
    }

    /// Size of the file in bytes (what it occupies in flash).
    pub fn file_len(&self) -> usize {
        self.len
    }

    /// Total parameters after folding.
    pub fn parameters(&self) -> usize {
        // Saturating: the layers' weights may overlap in a crafted file.
        self.layers
            .iter()
            .fold(0, |n: usize, l| n.saturating_add(l.parameters()))
    }

    /// Refuses a pipeline whose grid, blur, threshold or region of interest differ from those
    /// the model was trained with. The colour tree is not checked (see [`PreprocessSettings`]);
    /// compare [`Model::tree`] with the pipeline's tree to tell the user.
    pub fn check_preprocess(&self, config: &Config) -> Result<(), NnError> {
        let model = self.preprocess;
        let pipeline = PreprocessSettings::of(config);
        let setting = if (model.grid_width, model.grid_height)
            != (pipeline.grid_width, pipeline.grid_height)
        {
            Setting::Grid
        } else if model.blur != pipeline.blur {
            Setting::Blur
        } else if model.threshold != pipeline.threshold {
            Setting::Threshold
        } else if model.roi != pipeline.roi {
            Setting::Roi
        } else {
            return Ok(());
        };
        Err(NnError::PreprocessMismatch {
            setting,
            model,
            pipeline,
        })
    }
}

/// CRC-32 (IEEE, as zlib and PNG).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(bytes);
    h.finalize()
}

/// One layer to encode: kind, activation, and its kernel and bias values.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LayerSpec<'w> {
    /// What the layer computes.
    pub kind: LayerKind,
    /// Activation.
    pub activation: Activation,
    /// Kernel values in the layout of [`LayerKind`] (f32 files).
    pub kernel: &'w [f32],
    /// Bias values (f32 files).
    pub bias: &'w [f32],
    /// The int8 form (int8 files; every layer with weights must have it).
    pub quant: Option<QuantSpec<'w>>,
}

/// The int8 form of a Dense or Conv1d layer.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct QuantSpec<'w> {
    /// Input zero point.
    pub input_zero_point: i32,
    /// Output zero point.
    pub output_zero_point: i32,
    /// Output scale.
    pub output_scale: f32,
    /// Zero point of the requantised accumulator (pre-activation for softsign).
    pub requant_zero_point: i32,
    /// int32 bias per output.
    pub bias: &'w [i32],
    /// Requantisation multiplier per output.
    pub multiplier: &'w [i32],
    /// Requantisation shift per output.
    pub shift: &'w [i32],
    /// Softsign table (pre-activation `q + 128` → output), softsign layers only.
    pub lut: Option<&'w [i8; 256]>,
    /// int8 weights in the layout of [`LayerKind`].
    pub weights: &'w [i8],
}

fn spec_bytes(l: &LayerSpec<'_>) -> usize {
    match l.quant {
        Some(q) => {
            16 + 12 * q.bias.len() + q.lut.map_or(0, |_| 256) + q.weights.len().next_multiple_of(4)
        }
        None => (l.kernel.len() + l.bias.len()) * 4,
    }
}

/// Everything a model file holds besides its layers.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header<'t> {
    /// Input shape (rows, cols).
    pub input: (u16, u16),
    /// Training preprocessing.
    pub preprocess: PreprocessSettings,
    /// Colour-tree name (at most 32 bytes).
    pub tree: &'t str,
    /// Provenance text (at most 65535 bytes).
    pub provenance: &'t str,
    /// Whether the layers are int8 (each with weights carries a [`QuantSpec`]).
    pub int8: bool,
}

/// Bytes [`encode`] writes for these layers.
pub fn encoded_len(header: &Header<'_>, layers: &[LayerSpec<'_>]) -> usize {
    let weights: usize = layers.iter().map(spec_bytes).sum();
    HEADER_LEN
        + header.provenance.len().next_multiple_of(4)
        + layers.len() * RECORD_LEN
        + weights
        + 4
}

/// Writes a model file into `out` (at least [`encoded_len`] bytes) and returns its length. The
/// result is checked with [`Model::parse`], so an inconsistent model is an error here already.
pub fn encode(
    header: &Header<'_>,
    layers: &[LayerSpec<'_>],
    out: &mut [u8],
) -> Result<usize, NnError> {
    let len = encoded_len(header, layers);
    if out.len() < len || header.tree.len() > 32 || header.provenance.len() > u16::MAX as usize {
        return Err(NnError::Truncated {
            needed: len,
            got: out.len(),
        });
    }
    if layers.len() > MAX_LAYERS {
        return Err(NnError::TooManyLayers(layers.len()));
    }
    let out = &mut out[..len];
    out.fill(0);
    out[..8].copy_from_slice(&MAGIC);
    out[8..10].copy_from_slice(&VERSION.to_le_bytes());
    out[10] = if header.int8 {
        PRECISION_INT8
    } else {
        PRECISION_F32
    };
    out[11] = layers.len() as u8;
    out[12..16].copy_from_slice(&(len as u32).to_le_bytes());
    out[16..18].copy_from_slice(&header.input.0.to_le_bytes());
    out[18..20].copy_from_slice(&header.input.1.to_le_bytes());
    let p = header.preprocess;
    out[20..24].copy_from_slice(&[p.grid_width, p.grid_height, p.blur, p.threshold]);
    if let Some(r) = p.roi {
        for (at, v) in [60, 62, 64, 66]
            .into_iter()
            .zip([r.x, r.y, r.width, r.height])
        {
            let v = u16::try_from(v).map_err(|_| NnError::BadShape { index: 0 })?;
            out[at..at + 2].copy_from_slice(&v.to_le_bytes());
        }
    }
    out[24..24 + header.tree.len()].copy_from_slice(header.tree.as_bytes());
    out[56..58].copy_from_slice(&(header.provenance.len() as u16).to_le_bytes());
    out[HEADER_LEN..HEADER_LEN + header.provenance.len()]
        .copy_from_slice(header.provenance.as_bytes());
    let records = HEADER_LEN + header.provenance.len().next_multiple_of(4);
    let mut offset = records + layers.len() * RECORD_LEN;
    for (i, l) in layers.iter().enumerate() {
        let (code, a, b) = match l.kind {
            LayerKind::Dense { inputs, outputs } => (1u8, inputs, outputs),
            LayerKind::Conv1d { kernel, filters } => (2, kernel, filters),
            LayerKind::MaxPoolRows { pool } => (3, pool, 0),
            LayerKind::Flatten => (4, 0, 0),
        };
        let wlen = spec_bytes(l);
        let r = &mut out[records + i * RECORD_LEN..records + (i + 1) * RECORD_LEN];
        r[0] = code;
        r[1] = l.activation.code();
        r[4..8].copy_from_slice(&a.to_le_bytes());
        r[8..12].copy_from_slice(&b.to_le_bytes());
        r[16..20].copy_from_slice(&(if wlen > 0 { offset as u32 } else { 0 }).to_le_bytes());
        r[20..24].copy_from_slice(&(wlen as u32).to_le_bytes());
        let blob = &mut out[offset..offset + wlen];
        match l.quant {
            Some(q) => {
                let mut at = 0;
                let mut put = |b: &[u8]| {
                    blob[at..at + b.len()].copy_from_slice(b);
                    at += b.len();
                };
                put(&q.input_zero_point.to_le_bytes());
                put(&q.output_zero_point.to_le_bytes());
                put(&q.output_scale.to_le_bytes());
                put(&q.requant_zero_point.to_le_bytes());
                for v in q.bias.iter().chain(q.multiplier).chain(q.shift) {
                    put(&v.to_le_bytes());
                }
                if let Some(lut) = q.lut {
                    for &v in lut {
                        put(&[v as u8]);
                    }
                }
                for &v in q.weights {
                    put(&[v as u8]);
                }
            }
            None => {
                for (k, v) in l.kernel.iter().chain(l.bias).enumerate() {
                    blob[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        offset += wlen;
    }
    let crc = crc32(&out[..len - 4]);
    out[len - 4..].copy_from_slice(&crc.to_le_bytes());
    Model::parse(out)?;
    Ok(len)
}
