//! Parsing and checking a `.tgm` file: [`Model::parse`] and the layers it borrows.

use super::super::{Activation, LayerKind, NnError};
use super::{
    HEADER_LEN, HEADER_LEN_V1, MAGIC, MAX_DIM, MAX_ELEMENTS, MAX_LAYERS, MAX_OUTPUT_SCALE,
    PRECISION_F32, PRECISION_INT8, PreprocessSettings, RECORD_LEN, Setting, VERSION, crc32,
    max_int8_bias,
};
use crate::preprocess::{Config, Roi};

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

    /// The multipliers and the shifts of all outputs, as stored (little-endian `i32`s).
    #[inline(always)]
    pub(crate) fn requant_bytes(&self) -> (&[u8], &[u8]) {
        (self.multiplier, self.shift)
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

    /// The whole int8 kernel, as stored.
    #[inline(always)]
    pub(crate) fn kernel_i8(&self) -> &[u8] {
        self.kernel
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

/// A model in a log line: its precision and shape, never its weights.
#[cfg(feature = "defmt")]
impl defmt::Format for Model<'_> {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(
            f,
            "{=str} model: {=usize} inputs, {=usize} outputs, {=usize} layers, {=usize} parameters",
            if self.is_int8() { "int8" } else { "f32" },
            self.inputs(),
            self.outputs(),
            self.layers().len(),
            self.parameters()
        );
    }
}
