//! The reference engine: every layer fully materialised, written as plainly as the layer
//! definitions in [`LayerKind`](super::LayerKind). Tests compare the fast engine with it.

use super::format::Model;
use super::{LayerKind, NnError};
use crate::preprocess::Grid;

/// `f32` values of scratch [`run`] needs: two buffers of the largest activation.
pub fn scratch_len(model: &Model<'_>) -> usize {
    let largest = model
        .layers()
        .iter()
        .map(|l| l.output.0 * l.output.1)
        .fold(model.inputs(), usize::max);
    2 * largest
}

/// Checks a naive-engine call: precision, input size, scratch and output lengths. Returns the
/// number of inputs and the scratch values needed.
pub(crate) fn check_call(
    model: &Model<'_>,
    int8: bool,
    grid: &Grid,
    scratch: usize,
    out: usize,
) -> Result<(usize, usize), NnError> {
    if model.is_int8() != int8 {
        return Err(NnError::WrongPrecision);
    }
    let n = model.inputs();
    if grid.len() != n {
        return Err(NnError::WrongIo {
            inputs: n,
            given: grid.len(),
        });
    }
    let needed = scratch_len(model);
    if scratch < needed {
        return Err(NnError::ScratchTooSmall {
            needed,
            given: scratch,
        });
    }
    if out < model.outputs() {
        return Err(NnError::OutputTooSmall {
            needed: model.outputs(),
        });
    }
    Ok((n, needed))
}

/// Runs `model` on `grid` and writes its outputs to `out`.
pub fn run(
    model: &Model<'_>,
    grid: &Grid,
    scratch: &mut [f32],
    out: &mut [f32],
) -> Result<(), NnError> {
    run_observed(model, grid, scratch, out, &mut |_, _, _| {})
}

/// [`run`], calling `observe(layer, activated, values)` with each layer's output before
/// (`activated = false`) and after its activation — what int8 calibration records.
pub fn run_observed(
    model: &Model<'_>,
    grid: &Grid,
    scratch: &mut [f32],
    out: &mut [f32],
    observe: &mut dyn FnMut(usize, bool, &[f32]),
) -> Result<(), NnError> {
    let (n, needed) = check_call(model, false, grid, scratch.len(), out.len())?;
    let (mut a, mut b) = scratch[..needed].split_at_mut(needed / 2);
    for (i, v) in a[..n].iter_mut().enumerate() {
        *v = if grid.bit(i) { 1.0 } else { 0.0 };
    }
    for (index, l) in model.layers().iter().enumerate() {
        let (rows, cols) = l.input;
        let (orows, ocols) = l.output;
        match l.kind {
            LayerKind::Dense { inputs, outputs } => {
                let (ni, no) = (inputs as usize, outputs as usize);
                for r in 0..rows {
                    for o in 0..no {
                        let mut acc = l.b(o);
                        for i in 0..ni {
                            acc += a[r * cols + i] * l.w(i * no + o);
                        }
                        b[r * ocols + o] = acc;
                    }
                }
            }
            LayerKind::Conv1d { kernel, filters } => {
                let (k, nf) = (kernel as usize, filters as usize);
                for f in 0..nf {
                    for p in 0..ocols {
                        let mut acc = l.b(f);
                        for j in 0..k {
                            acc += l.w(j * nf + f) * a[p + j];
                        }
                        b[f * ocols + p] = acc;
                    }
                }
            }
            LayerKind::MaxPoolRows { pool } => {
                let pool = pool as usize;
                for i in 0..orows {
                    for c in 0..ocols {
                        let mut m = f32::NEG_INFINITY;
                        for r in i * pool..(i + 1) * pool {
                            m = m.max(a[r * cols + c]);
                        }
                        b[i * ocols + c] = m;
                    }
                }
            }
            LayerKind::Flatten => b[..rows * cols].copy_from_slice(&a[..rows * cols]),
        }
        let len = orows * ocols;
        observe(index, false, &b[..len]);
        for v in &mut b[..len] {
            *v = l.activation.apply(*v);
        }
        observe(index, true, &b[..len]);
        core::mem::swap(&mut a, &mut b);
    }
    out[..model.outputs()].copy_from_slice(&a[..model.outputs()]);
    Ok(())
}
