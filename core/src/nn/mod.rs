//! Inference: the paper's MLP and 1D CNN (and other sequential stacks of the same layers) from a
//! validated, zero-copy model file.
//!
//! - [`Model`] — parses and checks a `.tgm` model file ([`format`]) straight from `&[u8]` (e.g.
//!   `include_bytes!` in flash): magic, version, sizes, CRC-32, shapes, preprocessing settings.
//! - [`naive`] — the reference engine: every layer materialised, plain loops. Used by tests.
//! - [`fast`] — the engine firmware runs: it exploits the binary input exactly (the first Dense
//!   sums the weight rows of set bits; Conv1D + softsign + max-pool becomes a table over each
//!   position's 3-bit pattern, and the Dense after it sums its weights per pattern first) and
//!   streams the CNN row by row, never holding a (307, 1022) or (102, 1022) tensor.
//!
//! - [`Network`] — a model on the fast engine of its precision (f32 or int8), as the guide runs
//!   it.
//!
//! Activations are laid out as (rows, cols), row-major. The input is the grid as 1 x N values
//! in {0, 1}. [`int8`] holds both engines for int8 models (the TFLite scheme, [`quant`]).

pub mod fast;
pub mod format;
pub mod int8;
pub mod kernel;
pub mod naive;
mod network;
mod plan;
pub mod quant;
#[cfg(test)]
mod tests;

use core::fmt;

pub use format::{Model, PreprocessSettings};
pub use network::{Network, ScratchLen};

/// A layer's activation function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Activation {
    /// Identity.
    Linear,
    /// `max(0, x)`.
    Relu,
    /// `x / (1 + |x|)`.
    Softsign,
}

impl Activation {
    /// Applies the activation to one value.
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Linear => x,
            Activation::Relu => x.max(0.0),
            Activation::Softsign => x / (1.0 + x.abs()),
        }
    }

    pub(crate) fn from_code(code: u8) -> Option<Activation> {
        match code {
            0 => Some(Activation::Linear),
            1 => Some(Activation::Relu),
            2 => Some(Activation::Softsign),
            _ => None,
        }
    }

    /// The code stored in model files.
    pub const fn code(self) -> u8 {
        match self {
            Activation::Linear => 0,
            Activation::Relu => 1,
            Activation::Softsign => 2,
        }
    }
}

/// One layer after conversion (BatchNorm folded, Dropout removed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LayerKind {
    /// `y[r][o] = act(b[o] + Σ_i x[r][i] W[i][o])` for every row `r`: Keras Dense on the last
    /// axis, and equally a channels-last Conv1D with kernel size 1. Weights `[inputs][outputs]`.
    Dense {
        /// Inputs per row.
        inputs: u32,
        /// Outputs per row.
        outputs: u32,
    },
    /// Channels-first Conv1D over a 1 x L input, valid padding, stride 1:
    /// `y[f][p] = act(b[f] + Σ_j W[j][f] x[p + j])`, output (filters, L - kernel + 1).
    /// Weights `[kernel][filters]`.
    Conv1d {
        /// Kernel size.
        kernel: u32,
        /// Filters.
        filters: u32,
    },
    /// Max over groups of `pool` consecutive rows (Keras MaxPooling1D over the filter axis):
    /// (R, C) → (R / pool, C), a remainder of rows is dropped.
    MaxPoolRows {
        /// Rows per group.
        pool: u32,
    },
    /// (R, C) → (1, R * C).
    Flatten,
}

/// Why a model cannot be loaded or run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum NnError {
    /// The file is shorter than its header or than the length it declares.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// The file does not start with the model magic.
    BadMagic,
    /// A format version this build does not read.
    UnsupportedVersion(u16),
    /// A precision this build does not run (only f32 so far).
    UnsupportedPrecision(u8),
    /// The declared length differs from the buffer's.
    LengthMismatch {
        /// Length in the header.
        declared: usize,
        /// Buffer length.
        actual: usize,
    },
    /// The CRC-32 over the file does not match.
    ChecksumMismatch {
        /// CRC stored in the file.
        stored: u32,
        /// CRC computed.
        computed: u32,
    },
    /// More layers than [`format::MAX_LAYERS`].
    TooManyLayers(usize),
    /// Layer `index` has an unknown kind or activation code.
    UnknownLayer {
        /// Layer index.
        index: usize,
    },
    /// Layer `index` does not fit the shape it receives, or has absurd sizes (a dimension above
    /// [`format::MAX_DIM`], a tensor above [`format::MAX_ELEMENTS`] values, or a size product
    /// past `u32::MAX`).
    BadShape {
        /// Layer index.
        index: usize,
    },
    /// Layer `index`'s weights lie outside the file, are misaligned or have the wrong length
    /// (including a length past `u32::MAX`), or its int8 zero points, scale, multipliers or
    /// shifts are out of range.
    BadWeights {
        /// Layer index.
        index: usize,
    },
    /// Layer `index`'s int8 bias for output `output` is so large that the layer's `i32`
    /// accumulator could overflow (the bound: [`format::max_int8_bias`]).
    BiasOutOfRange {
        /// Layer index.
        index: usize,
        /// Output (channel) whose bias is out of range.
        output: usize,
    },
    /// The provenance text or tree name is not UTF-8.
    BadText,
    /// The input size differs from the grid's, or the output is not one row.
    WrongIo {
        /// Input values the model expects.
        inputs: usize,
        /// Values given.
        given: usize,
    },
    /// An f32 engine was given an int8 model or the other way round.
    WrongPrecision,
    /// The caller's scratch buffer is too small.
    ScratchTooSmall {
        /// `f32` values needed.
        needed: usize,
        /// Values given.
        given: usize,
    },
    /// The output buffer is too small.
    OutputTooSmall {
        /// Values needed.
        needed: usize,
    },
    /// The fast engine does not support this layer sequence (the naive engine does).
    FastUnsupported {
        /// Layer index where the fast plan fails.
        index: usize,
    },
    /// The model was trained with other preprocessing settings than the pipeline's.
    PreprocessMismatch {
        /// The first setting that differs.
        setting: format::Setting,
        /// The model's settings.
        model: format::PreprocessSettings,
        /// The pipeline's settings.
        pipeline: format::PreprocessSettings,
    },
}

impl fmt::Display for NnError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            NnError::Truncated { needed, got } => {
                write!(f, "model file truncated: {got} bytes, needs {needed}")
            }
            NnError::BadMagic => write!(f, "not a trajguide model file (bad magic)"),
            NnError::UnsupportedVersion(v) => {
                write!(f, "model format version {v} is not supported")
            }
            NnError::UnsupportedPrecision(p) => {
                write!(f, "model precision code {p} is not supported by this build")
            }
            NnError::LengthMismatch { declared, actual } => write!(
                f,
                "model file is {actual} bytes but its header says {declared}"
            ),
            NnError::ChecksumMismatch { stored, computed } => write!(
                f,
                "model checksum mismatch (stored {stored:#010x}, computed {computed:#010x}): file corrupted"
            ),
            NnError::TooManyLayers(n) => write!(
                f,
                "model has {n} layers, at most {} are supported",
                format::MAX_LAYERS
            ),
            NnError::UnknownLayer { index } => {
                write!(f, "layer {index}: unknown kind or activation")
            }
            NnError::BadShape { index } => {
                write!(f, "layer {index}: sizes do not fit the shape it receives")
            }
            NnError::BadWeights { index } => {
                write!(
                    f,
                    "layer {index}: weights outside the file, misaligned, of the wrong length \
                     or with int8 parameters out of range"
                )
            }
            NnError::BiasOutOfRange { index, output } => write!(
                f,
                "layer {index}: int8 bias of output {output} is out of range (the 32-bit \
                 accumulator could overflow)"
            ),
            NnError::BadText => write!(f, "model provenance or tree name is not UTF-8"),
            NnError::WrongIo { inputs, given } => {
                write!(f, "model expects {inputs} inputs, got {given}")
            }
            NnError::WrongPrecision => {
                write!(f, "model precision does not match the engine (f32 vs int8)")
            }
            NnError::ScratchTooSmall { needed, given } => {
                write!(
                    f,
                    "scratch buffer holds {given} values, the model needs {needed}"
                )
            }
            NnError::OutputTooSmall { needed } => {
                write!(f, "output buffer must hold {needed} values")
            }
            NnError::FastUnsupported { index } => {
                write!(f, "layer {index}: not supported by the fast engine")
            }
            NnError::PreprocessMismatch {
                setting,
                model,
                pipeline,
            } => {
                let name = setting.name();
                write!(f, "the model was trained with {name} ")?;
                setting.write_value(&model, f)?;
                write!(f, " but the pipeline uses {name} ")?;
                setting.write_value(&pipeline, f)
            }
        }
    }
}

impl core::error::Error for NnError {}
