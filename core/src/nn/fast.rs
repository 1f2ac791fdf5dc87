//! The fast engine: exact rearrangements that exploit the binary input, and row streaming.
//!
//! *MLP head* — the first Dense on the 0/1 grid (one row) is `b + Σ W[i]` over the set bits only.
//!
//! *CNN head* — Conv1d (kernel k ≤ 4) → MaxPoolRows → Dense. Each conv position sees a k-bit
//! pattern `q`, so pooled row `i` at position `p` is `table[i][q_p]` (2^k entries per pooled row,
//! computed once from the weights). The Dense over positions then becomes
//! `b + Σ_q table[i][q] · S[q]` with `S[q] = Σ_{p: q_p = q} W[p]`, computed once per frame
//! (`S[0]` from the precomputed column sums, so only positions with set bits cost anything).
//! While that Dense is linear and followed by another Dense, `S` is pushed through it
//! (`U[q] = W_nextᵀ S[q]`), so the next layer also costs 2^k rows instead of one per pooled row.
//! The rows that follow are streamed one at a time through the remaining per-row layers into
//! the Flatten + Dense accumulator: no (307, 1022) or (102, 1022) tensor ever exists.
//!
//! Results equal the [`naive`](super::naive) engine up to float summation order (tests: within
//! 1e-4).

use super::NnError;
use super::format::{Layer, Model};
use super::plan::{Head, Regions, Shape, shape};
use crate::preprocess::Grid;

pub use super::plan::MAX_PATTERN_KERNEL;

/// Where each part of the scratch buffer lives, in `f32` values.
#[derive(Clone, Copy, Debug)]
struct Layout {
    head: Head,
    tail: usize,
    flatten: Option<usize>,
    table: usize,
    colsum: usize,
    bias: usize,
    s: usize,
    u: usize,
    row_a: usize,
    width: usize,
    total: usize,
}

fn plan(model: &Model<'_>) -> Result<Layout, NnError> {
    let layers = model.layers();
    let Shape {
        head,
        tail,
        flatten,
        width,
    } = shape(model, true)?;
    let (mut table, mut colsum, mut bias, mut s, mut u) = (0, 0, 0, 0, 0);
    let mut regions = Regions(0);
    let mut take = |n: usize| regions.take(n);
    if let Head::Patterns {
        kernel, rows, last, ..
    } = head
    {
        let patterns = 1 << kernel;
        let out2 = layers[2].output.1;
        let out_last = layers[last].output.1;
        table = take(rows * patterns);
        colsum = take(out2);
        bias = take(out_last);
        s = take(patterns * out2);
        // Without a push the per-pattern rows are S itself.
        u = if last == 2 {
            s
        } else {
            take(patterns * out_last)
        };
    }
    let row_a = take(width);
    // row_b and the Flatten accumulator follow row_a.
    take(2 * width);
    Ok(Layout {
        head,
        tail,
        flatten,
        table,
        colsum,
        bias,
        s,
        u,
        row_a,
        width,
        total: regions.0,
    })
}

/// `f32` values of scratch the fast engine needs for `model`.
pub fn scratch_len(model: &Model<'_>) -> Result<usize, NnError> {
    plan(model).map(|l| l.total)
}

/// Scratch (`f32` values) for the paper's MLP (1024-300-200-200-2): three rows of 300.
pub const PAPER_MLP_SCRATCH: usize = 3 * 300;
/// Scratch (`f32` values) for the paper's CNN as `trajguide convert` lowers it (Dense 207 and the
/// kernel-1 Conv1D fused into one Dense 1022 → 100): pattern tables (102 x 8), column sums (100),
/// bias (100), S (8 x 100) and three rows of 100.
pub const PAPER_CNN_SCRATCH: usize = 102 * 8 + 100 + 100 + 8 * 100 + 3 * 100;

/// `y[..out] = b + Σ_i x[i] W[i]` for one row through a Dense layer (no activation).
#[inline]
fn dense_row(l: &Layer<'_>, x: &[f32], y: &mut [f32]) {
    let (ni, no) = (l.input.1, l.output.1);
    let y = &mut y[..no];
    for (o, v) in y.iter_mut().enumerate() {
        *v = l.b(o);
    }
    for (i, &xi) in x[..ni].iter().enumerate() {
        if xi != 0.0 {
            axpy(xi, l.kernel_row(i, no), y);
        }
    }
}

/// `y += a * w` with `w` as little-endian f32 bytes.
#[inline(always)]
fn axpy(a: f32, w: &[u8], y: &mut [f32]) {
    for (v, c) in y.iter_mut().zip(w.chunks_exact(4)) {
        *v += a * f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
}

/// A model prepared for the fast engine, with its weight-only tables in the scratch buffer.
pub struct Engine<'m, 's> {
    model: &'m Model<'m>,
    layout: Layout,
    scratch: &'s mut [f32],
}

impl<'m, 's> Engine<'m, 's> {
    /// Plans `model`, checks `scratch` is large enough and fills the weight-only tables.
    pub fn new(model: &'m Model<'m>, scratch: &'s mut [f32]) -> Result<Engine<'m, 's>, NnError> {
        if model.is_int8() {
            return Err(NnError::WrongPrecision);
        }
        let layout = plan(model)?;
        if scratch.len() < layout.total {
            return Err(NnError::ScratchTooSmall {
                needed: layout.total,
                given: scratch.len(),
            });
        }
        let mut e = Engine {
            model,
            layout,
            scratch,
        };
        e.prepare();
        Ok(e)
    }

    fn prepare(&mut self) {
        let Head::Patterns {
            kernel,
            pool,
            rows,
            last,
        } = self.layout.head
        else {
            return;
        };
        let layers = self.model.layers();
        let (conv, d2) = (&layers[0], &layers[2]);
        let nf = conv.output.0;
        let patterns = 1 << kernel;
        let lay = self.layout;
        for i in 0..rows {
            for q in 0..patterns {
                let mut m = f32::NEG_INFINITY;
                for f in i * pool..(i + 1) * pool {
                    let mut acc = conv.b(f);
                    for j in 0..kernel {
                        if q >> j & 1 == 1 {
                            acc += conv.w(j * nf + f);
                        }
                    }
                    m = m.max(conv.activation.apply(acc));
                }
                self.scratch[lay.table + i * patterns + q] = layers[1].activation.apply(m);
            }
        }
        let out2 = d2.output.1;
        let colsum = &mut self.scratch[lay.colsum..lay.colsum + out2];
        colsum.fill(0.0);
        for p in 0..d2.input.1 {
            axpy(1.0, d2.kernel_row(p, out2), colsum);
        }
        // The bias after d2 and the layer it is pushed through, with the per-frame S area (at
        // least 2^k x out2 values, unused until a frame arrives) as temporary space.
        let (pre, frame) = self.scratch.split_at_mut(lay.s);
        let d2_bias = &mut frame[..out2];
        for (o, v) in d2_bias.iter_mut().enumerate() {
            *v = d2.b(o);
        }
        let bias = &mut pre[lay.bias..lay.bias + layers[last].output.1];
        if last == 2 {
            bias.copy_from_slice(d2_bias);
        } else {
            let l = &layers[last];
            let no = l.output.1;
            for (o, v) in bias.iter_mut().enumerate() {
                *v = l.b(o);
            }
            for (i, &x) in d2_bias.iter().enumerate() {
                axpy(x, l.kernel_row(i, no), bias);
            }
        }
    }

    /// Scratch values this engine uses.
    pub fn scratch_len(&self) -> usize {
        self.layout.total
    }

    /// Runs the model on `grid`, writing its outputs to `out`.
    pub fn run(&mut self, grid: &Grid, out: &mut [f32]) -> Result<(), NnError> {
        let model = self.model;
        let n = model.inputs();
        if grid.len() != n {
            return Err(NnError::WrongIo {
                inputs: n,
                given: grid.len(),
            });
        }
        if out.len() < model.outputs() {
            return Err(NnError::OutputTooSmall {
                needed: model.outputs(),
            });
        }
        let layers = model.layers();
        let lay = self.layout;
        let w = lay.width;
        let (pre, rows_buf) = self.scratch.split_at_mut(lay.row_a);
        let (row_a, rest) = rows_buf.split_at_mut(w);
        let (row_b, rest) = rest.split_at_mut(w);
        let acc = &mut rest[..w];
        let tail_end = lay.flatten.unwrap_or(layers.len());
        let head_rows = match lay.head {
            Head::Dense => 1,
            Head::Patterns { rows, .. } => rows,
        };
        if let Head::Patterns { kernel, last, .. } = lay.head {
            frame_patterns(layers, &lay, kernel, last, grid, pre);
        }
        if let Some(f) = lay.flatten {
            let fd = &layers[f + 1];
            for (o, v) in acc[..fd.output.1].iter_mut().enumerate() {
                *v = fd.b(o);
            }
        }
        for i in 0..head_rows {
            // The head's output for row i, in row_a.
            let mut width = match lay.head {
                Head::Dense => {
                    let l = &layers[0];
                    let no = l.output.1;
                    for (o, v) in row_a[..no].iter_mut().enumerate() {
                        *v = l.b(o);
                    }
                    for bit in 0..n {
                        if grid.bit(bit) {
                            axpy(1.0, l.kernel_row(bit, no), &mut row_a[..no]);
                        }
                    }
                    for v in &mut row_a[..no] {
                        *v = l.activation.apply(*v);
                    }
                    no
                }
                Head::Patterns { kernel, last, .. } => {
                    let patterns = 1 << kernel;
                    let l = &layers[last];
                    let no = l.output.1;
                    row_a[..no].copy_from_slice(&pre[lay.bias..lay.bias + no]);
                    for q in 0..patterns {
                        let t = pre[lay.table + i * patterns + q];
                        let uq = &pre[lay.u + q * no..lay.u + (q + 1) * no];
                        for (v, &x) in row_a[..no].iter_mut().zip(uq) {
                            *v += t * x;
                        }
                    }
                    for v in &mut row_a[..no] {
                        *v = l.activation.apply(*v);
                    }
                    no
                }
            };
            for l in &layers[lay.tail..tail_end] {
                dense_row(l, &row_a[..width], row_b);
                width = l.output.1;
                for (a, &b) in row_a[..width].iter_mut().zip(&row_b[..width]) {
                    *a = l.activation.apply(b);
                }
            }
            if let Some(f) = lay.flatten {
                let (flatten, fd) = (layers[f].activation, &layers[f + 1]);
                let no = fd.output.1;
                for (c, &x) in row_a[..width].iter().enumerate() {
                    let x = flatten.apply(x);
                    axpy(x, fd.kernel_row(i * width + c, no), &mut acc[..no]);
                }
            }
        }
        let result: &[f32] = match lay.flatten {
            None => &row_a[..model.outputs()],
            Some(f) => {
                let fd = &layers[f + 1];
                let mut width = fd.output.1;
                for v in &mut acc[..width] {
                    *v = fd.activation.apply(*v);
                }
                row_a[..width].copy_from_slice(&acc[..width]);
                for l in &layers[f + 2..] {
                    dense_row(l, &row_a[..width], row_b);
                    width = l.output.1;
                    for (a, &b) in row_a[..width].iter_mut().zip(&row_b[..width]) {
                        *a = l.activation.apply(b);
                    }
                }
                &row_a[..model.outputs()]
            }
        };
        out[..model.outputs()].copy_from_slice(result);
        Ok(())
    }
}

/// Per frame: `S[q]` over the conv positions' patterns, then `U = S` pushed through the linear
/// Dense layers 3..=last (without biases, which are precomputed).
fn frame_patterns(
    layers: &[Layer<'_>],
    lay: &Layout,
    kernel: usize,
    last: usize,
    grid: &Grid,
    pre: &mut [f32],
) {
    let patterns = 1 << kernel;
    let d2 = &layers[2];
    let out2 = d2.output.1;
    let (head, s_u) = pre.split_at_mut(lay.s);
    let (s, u) = s_u.split_at_mut(patterns * out2);
    let s = &mut s[..patterns * out2];
    s.fill(0.0);
    let positions = d2.input.1;
    for p in 0..positions {
        let mut q = 0;
        for j in 0..kernel {
            q |= (grid.bit(p + j) as usize) << j;
        }
        if q != 0 {
            axpy(
                1.0,
                d2.kernel_row(p, out2),
                &mut s[q * out2..(q + 1) * out2],
            );
        }
    }
    // S[0] = column sums minus the other patterns' rows.
    let colsum = &head[lay.colsum..lay.colsum + out2];
    let (s0, others) = s.split_at_mut(out2);
    s0.copy_from_slice(colsum);
    for sq in others.chunks_exact(out2) {
        for (a, &b) in s0.iter_mut().zip(sq) {
            *a -= b;
        }
    }
    if last == 2 {
        // U aliases S (see `plan`).
        return;
    }
    // Push through layers 3..=last: U[q] = W^T ... W^T S[q]. Only one push is supported in
    // place (the plan pushes while it pays; two pushes would need a second buffer).
    let l = &layers[3];
    let no = l.output.1;
    for q in 0..patterns {
        let uq = &mut u[q * no..(q + 1) * no];
        uq.fill(0.0);
        for (c, &x) in s[q * out2..(q + 1) * out2].iter().enumerate() {
            axpy(x, l.kernel_row(c, no), uq);
        }
    }
}
