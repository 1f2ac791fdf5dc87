//! A model on the fast engine of its precision: [`Network`] is what the guide, the tools and
//! the firmware run, whichever precision the `.tgm` file holds.

use super::format::Model;
use super::{NnError, fast, int8};
use crate::preprocess::Grid;

/// The scratch a [`Network`] needs: `f32` values for an f32 model, `i32` values for an int8
/// one ([`Network::scratch_len`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ScratchLen {
    /// An f32 model: this many `f32` values.
    F32(usize),
    /// An int8 model: this many `i32` values.
    I32(usize),
}

/// The fast engine of a model's precision.
pub enum Network<'m, 's> {
    /// f32 engine ([`fast`]).
    F32(fast::Engine<'m, 's>),
    /// int8 engine ([`int8`]).
    Int8(int8::Engine<'m, 's>),
}

impl<'m, 's> Network<'m, 's> {
    /// The scratch `model`'s engine needs, or why the fast engines cannot run it.
    pub fn scratch_len(model: &Model<'_>) -> Result<ScratchLen, NnError> {
        Ok(if model.is_int8() {
            ScratchLen::I32(int8::scratch_len(model)?)
        } else {
            ScratchLen::F32(fast::scratch_len(model)?)
        })
    }

    /// The engine of `model`'s precision, working in `f32s` (f32 models) or `i32s` (int8
    /// models); the other buffer is not used and may be empty.
    pub fn new(
        model: &'m Model<'m>,
        f32s: &'s mut [f32],
        i32s: &'s mut [i32],
    ) -> Result<Network<'m, 's>, NnError> {
        Ok(if model.is_int8() {
            Network::Int8(int8::Engine::new(model, i32s)?)
        } else {
            Network::F32(fast::Engine::new(model, f32s)?)
        })
    }

    /// Whether the model is int8.
    pub fn is_int8(&self) -> bool {
        matches!(self, Network::Int8(_))
    }

    /// Runs the model on `grid`, writing its (dequantised) outputs to `out`.
    pub fn run(&mut self, grid: &Grid, out: &mut [f32]) -> Result<(), NnError> {
        match self {
            Network::F32(e) => e.run(grid, out),
            Network::Int8(e) => e.run(grid, out),
        }
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for Network<'_, '_> {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(
            f,
            "{=str} network",
            if self.is_int8() { "int8" } else { "f32" }
        );
    }
}
