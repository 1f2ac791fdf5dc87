//! What both fast engines ([`fast`](super::fast), [`int8`](super::int8)) need to know about a
//! model before they lay out their scratch: which head it starts with, where the streamed
//! per-row layers begin, where its Flatten is, and the widest row ever materialised.

use super::format::Model;
use super::{Activation, LayerKind, NnError};

/// Largest conv kernel the pattern tables support (2^4 = 16 patterns).
pub const MAX_PATTERN_KERNEL: usize = 4;

/// How a model's first layers are computed from the binary grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Head {
    /// Layer 0 is a Dense on the input: the weight rows of the set bits, summed.
    Dense,
    /// Layers 0..=2 are Conv1d, MaxPoolRows, Dense: per-pattern tables. `last` is the last
    /// Dense folded into the pattern basis (2 when nothing is pushed through).
    Patterns {
        /// Conv kernel (k-bit patterns).
        kernel: usize,
        /// Max-pool size over the conv's filter rows.
        pool: usize,
        /// Pooled rows.
        rows: usize,
        /// Last layer of the head.
        last: usize,
    },
}

/// A model as the fast engines stream it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Shape {
    /// The head.
    pub head: Head,
    /// First layer after the head.
    pub tail: usize,
    /// Index of the Flatten layer, if any.
    pub flatten: Option<usize>,
    /// Widest row materialised after the head: its output, the per-row layers' inputs and
    /// outputs, and the output (not the input) of the Dense after Flatten.
    pub width: usize,
}

/// The shape of `model` for a fast engine, or the first layer the engines cannot stream.
/// With `push`, a linear Dense of the CNN head followed by another Dense is pushed through
/// it when that pays (f32 only: in int8 it would skip a requantisation).
pub(crate) fn shape(model: &Model<'_>, push: bool) -> Result<Shape, NnError> {
    let layers = model.layers();
    let unsupported = |index| NnError::FastUnsupported { index };
    let first = layers.first().ok_or(unsupported(0))?;
    let dense = |i: usize| matches!(layers.get(i).map(|l| l.kind), Some(LayerKind::Dense { .. }));
    let (head, tail) = match first.kind {
        // The head streams one row: the input must be a single row (Conv1d's always is).
        LayerKind::Dense { .. } if first.input.0 != 1 => return Err(unsupported(0)),
        LayerKind::Dense { .. } => (Head::Dense, 1),
        LayerKind::Conv1d { kernel, .. } => {
            let kernel = kernel as usize;
            let pool = match layers.get(1).map(|l| l.kind) {
                Some(LayerKind::MaxPoolRows { pool }) => pool as usize,
                _ => return Err(unsupported(1)),
            };
            if kernel > MAX_PATTERN_KERNEL {
                return Err(unsupported(0));
            }
            if !dense(2) {
                return Err(unsupported(2));
            }
            let rows = layers[1].output.0;
            let pushed = push
                && layers[2].activation == Activation::Linear
                && dense(3)
                && (1 << kernel) < rows;
            let last = if pushed { 3 } else { 2 };
            (
                Head::Patterns {
                    kernel,
                    pool,
                    rows,
                    last,
                },
                last + 1,
            )
        }
        _ => return Err(unsupported(0)),
    };
    let mut flatten = None;
    for (i, l) in layers.iter().enumerate().skip(tail) {
        match l.kind {
            LayerKind::Dense { .. } => {}
            LayerKind::Flatten if flatten.is_none() && dense(i + 1) => flatten = Some(i),
            _ => return Err(unsupported(i)),
        }
    }
    if flatten.is_none() && layers[tail - 1].output.0 != 1 {
        return Err(unsupported(tail));
    }
    let width = layers
        .iter()
        .enumerate()
        .skip(tail)
        .map(|(i, l)| match l.kind {
            LayerKind::Dense { .. } if flatten == Some(i.wrapping_sub(1)) => l.output.1,
            LayerKind::Dense { .. } => l.input.1.max(l.output.1),
            _ => 0,
        })
        .fold(layers[tail - 1].output.1, usize::max);
    Ok(Shape {
        head,
        tail,
        flatten,
        width,
    })
}

/// Hands out consecutive regions of a scratch buffer: `take(n)` is the start of the next `n`
/// values.
pub(crate) struct Regions(pub usize);

impl Regions {
    /// The start of the next `n` values.
    pub fn take(&mut self, n: usize) -> usize {
        self.0 += n;
        self.0 - n
    }
}
