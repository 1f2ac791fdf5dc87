//! The int8 engines: a naive reference and the fast engine, both exact integer arithmetic of the
//! TFLite scheme ([`quant`](super::quant)), so their outputs are bit-identical.
//!
//! The fast engine uses the same binary-input rearrangements as the f32 one, which are exact in
//! integers: the first Dense sums the int8 weight rows of the set bits (`255 * Σ w`, because the
//! input is 127 or -128 around the zero point -128), and after Conv1d → MaxPoolRows the Dense
//! over positions is `Σ_q (t[i][q] - z) S[q]` with `S[q]` the per-pattern sums of its int8
//! weight rows. No linear maps are pushed through other layers here (that would skip a
//! requantisation); `trajguide convert` fuses such layers before quantising instead.

use super::format::{INPUT_ZERO_POINT, Layer, Model, Quant};
use super::kernel::{CHUNK, Kernel, add_rows, add_scaled, requantize_all};
use super::plan::{Head, Regions, Shape, shape};
use super::quant::requantize;
use super::{Activation, LayerKind, NnError};
use crate::preprocess::Grid;

#[inline(always)]
fn finish(l: &Layer<'_>, q: &Quant<'_>, o: usize, acc: i32) -> i8 {
    let v = requantize(acc, q.multiplier(o), q.shift(o), q.requant_zero_point);
    activate(l, q, v)
}

/// The layer's activation on a requantised value.
#[inline(always)]
fn activate(l: &Layer<'_>, q: &Quant<'_>, v: i8) -> i8 {
    match l.activation {
        Activation::Linear => v,
        Activation::Relu => v.max(q.output_zero_point.clamp(-128, 127) as i8),
        Activation::Softsign => q.lut(v),
    }
}

/// Patterns of a Conv1d window whose rows the engine gathers before adding them (kernel 3,
/// the paper's CNN); a wider window adds each row as it comes.
const MAX_PATTERNS: usize = 8;

/// [`finish`] for every output of `acc` (outputs `0..acc.len()`), requantising with `kernel`.
fn finish_all(kernel: Kernel, l: &Layer<'_>, q: &Quant<'_>, acc: &mut [i32]) {
    let (multipliers, shifts) = q.requant_bytes();
    requantize_all(kernel, acc, multipliers, shifts, q.requant_zero_point);
    if l.activation != Activation::Linear {
        for v in acc.iter_mut() {
            *v = activate(l, q, *v as i8) as i32;
        }
    }
}

fn quant<'m>(l: &'m Layer<'m>, index: usize) -> Result<&'m Quant<'m>, NnError> {
    l.quant().ok_or(NnError::BadWeights { index })
}

/// The output scale and zero point of the model (of its last layer with weights).
fn output_params(model: &Model<'_>) -> (f32, i32) {
    model
        .layers()
        .iter()
        .rev()
        .find_map(|l| l.quant().map(|q| (q.output_scale, q.output_zero_point)))
        .unwrap_or((1.0 / 255.0, INPUT_ZERO_POINT))
}

/// int8 values of scratch [`run_naive`] needs.
pub fn naive_scratch_len(model: &Model<'_>) -> usize {
    super::naive::scratch_len(model)
}

/// Runs an int8 `model` on `grid` layer by layer and writes the dequantised outputs to `out`.
pub fn run_naive(
    model: &Model<'_>,
    grid: &Grid,
    scratch: &mut [i8],
    out: &mut [f32],
) -> Result<(), NnError> {
    let (n, needed) = super::naive::check_call(model, true, grid, scratch.len(), out.len())?;
    let (mut a, mut b) = scratch[..needed].split_at_mut(needed / 2);
    for (i, v) in a[..n].iter_mut().enumerate() {
        *v = if grid.bit(i) { 127 } else { -128 };
    }
    for (index, l) in model.layers().iter().enumerate() {
        let (rows, cols) = l.input;
        let (orows, ocols) = l.output;
        match l.kind {
            LayerKind::Dense { inputs, outputs } => {
                let q = quant(l, index)?;
                let (ni, no) = (inputs as usize, outputs as usize);
                for r in 0..rows {
                    for o in 0..no {
                        let mut acc = l.bq(o);
                        for i in 0..ni {
                            acc += (a[r * cols + i] as i32 - q.input_zero_point)
                                * l.wq(i * no + o) as i32;
                        }
                        b[r * ocols + o] = finish(l, q, o, acc);
                    }
                }
            }
            LayerKind::Conv1d { kernel, filters } => {
                let q = quant(l, index)?;
                let (k, nf) = (kernel as usize, filters as usize);
                for f in 0..nf {
                    for p in 0..ocols {
                        let mut acc = l.bq(f);
                        for j in 0..k {
                            acc += l.wq(j * nf + f) as i32 * (a[p + j] as i32 - q.input_zero_point);
                        }
                        b[f * ocols + p] = finish(l, q, f, acc);
                    }
                }
            }
            LayerKind::MaxPoolRows { pool } => {
                let pool = pool as usize;
                for i in 0..orows {
                    for c in 0..ocols {
                        b[i * ocols + c] = (i * pool..(i + 1) * pool)
                            .map(|r| a[r * cols + c])
                            .max()
                            .unwrap_or(-128);
                    }
                }
            }
            LayerKind::Flatten => b[..rows * cols].copy_from_slice(&a[..rows * cols]),
        }
        core::mem::swap(&mut a, &mut b);
    }
    let (scale, zp) = output_params(model);
    for (o, &v) in out.iter_mut().zip(&a[..model.outputs()]) {
        *o = scale * (v as i32 - zp) as f32;
    }
    Ok(())
}

/// Where the fast int8 engine keeps things, in `i32` values of its scratch.
#[derive(Clone, Copy, Debug)]
struct Layout {
    /// `Some((kernel, pool, rows))` for a Conv1d → MaxPoolRows → Dense head.
    patterns: Option<(usize, usize, usize)>,
    tail: usize,
    flatten: Option<usize>,
    table: usize,
    colsum: usize,
    s: usize,
    row_a: usize,
    width: usize,
    total: usize,
}

fn plan(model: &Model<'_>) -> Result<Layout, NnError> {
    let layers = model.layers();
    let first = layers
        .first()
        .ok_or(NnError::FastUnsupported { index: 0 })?;
    if first
        .quant()
        .is_none_or(|q| q.input_zero_point != INPUT_ZERO_POINT)
    {
        return Err(NnError::FastUnsupported { index: 0 });
    }
    // No push-through in int8: the head ends at layer 2.
    let Shape {
        head,
        tail,
        flatten,
        width,
    } = shape(model, false)?;
    let patterns = match head {
        Head::Dense => None,
        Head::Patterns {
            kernel, pool, rows, ..
        } => Some((kernel, pool, rows)),
    };
    let mut regions = Regions(0);
    let mut take = |n: usize| regions.take(n);
    let (mut table, mut colsum, mut s) = (0, 0, 0);
    if let Some((kernel, _, rows)) = patterns {
        let out2 = layers[2].output.1;
        table = take(rows << kernel);
        colsum = take(out2);
        s = take(out2 << kernel);
    }
    let row_a = take(width);
    take(2 * width);
    Ok(Layout {
        patterns,
        tail,
        flatten,
        table,
        colsum,
        s,
        row_a,
        width,
        total: regions.0,
    })
}

/// `i32` values of scratch the fast int8 engine needs.
pub fn scratch_len(model: &Model<'_>) -> Result<usize, NnError> {
    plan(model).map(|l| l.total)
}

/// `acc += Σ (row, d) d · W[row]` over `inputs`, skipping `d = 0`: the rows of `l`'s int8
/// kernel (stride: its outputs) are gathered [`CHUNK`] at a time for `kernel`.
/// Each product fits in i16 (|d| ≤ 255, |w| ≤ 127).
fn accumulate(
    kernel: Kernel,
    l: &Layer<'_>,
    acc: &mut [i32],
    inputs: impl Iterator<Item = (usize, i32)>,
) {
    let stride = l.output.1;
    let (mut rows, mut d) = ([0u32; CHUNK], [0i16; CHUNK]);
    let mut n = 0;
    for (row, dk) in inputs {
        if dk == 0 {
            continue;
        }
        rows[n] = row as u32;
        d[n] = dk as i16;
        n += 1;
        if n == CHUNK {
            add_rows(kernel, acc, l.kernel_i8(), stride, &rows, &d);
            n = 0;
        }
    }
    add_rows(kernel, acc, l.kernel_i8(), stride, &rows[..n], &d[..n]);
}

/// `y = finish(b + Σ_i (x[i] - z) W[i])` for one row, skipping inputs at the zero point.
fn dense_row(kernel: Kernel, l: &Layer<'_>, q: &Quant<'_>, x: &[i32], y: &mut [i32]) {
    let (ni, no) = (l.input.1, l.output.1);
    let y = &mut y[..no];
    for (o, v) in y.iter_mut().enumerate() {
        *v = l.bq(o);
    }
    let z = q.input_zero_point;
    accumulate(
        kernel,
        l,
        y,
        x[..ni].iter().enumerate().map(|(i, &xi)| (i, xi - z)),
    );
    finish_all(kernel, l, q, y);
}

/// An int8 model prepared for the fast engine.
pub struct Engine<'m, 's> {
    model: &'m Model<'m>,
    layout: Layout,
    scratch: &'s mut [i32],
    kernel: Kernel,
}

impl<'m, 's> Engine<'m, 's> {
    /// Plans `model`, checks the scratch size and fills the weight-only tables.
    pub fn new(model: &'m Model<'m>, scratch: &'s mut [i32]) -> Result<Engine<'m, 's>, NnError> {
        if !model.is_int8() {
            return Err(NnError::WrongPrecision);
        }
        let layout = plan(model)?;
        if scratch.len() < layout.total {
            return Err(NnError::ScratchTooSmall {
                needed: layout.total,
                given: scratch.len(),
            });
        }
        let layers = model.layers();
        for (i, l) in layers.iter().enumerate() {
            if matches!(l.kind, LayerKind::Dense { .. } | LayerKind::Conv1d { .. }) {
                quant(l, i)?;
            }
        }
        if let Some((kernel, pool, rows)) = layout.patterns {
            let (conv, d2) = (&layers[0], &layers[2]);
            let q = quant(conv, 0)?;
            let nf = conv.output.0;
            for i in 0..rows {
                for pat in 0..1usize << kernel {
                    let mut m = i8::MIN;
                    for f in i * pool..(i + 1) * pool {
                        let mut acc = conv.bq(f);
                        for j in 0..kernel {
                            let x = if pat >> j & 1 == 1 { 127 } else { -128 };
                            acc += conv.wq(j * nf + f) as i32 * (x - q.input_zero_point);
                        }
                        m = m.max(finish(conv, q, f, acc));
                    }
                    scratch[layout.table + (i << kernel) + pat] = m as i32;
                }
            }
            let out2 = d2.output.1;
            let colsum = &mut scratch[layout.colsum..layout.colsum + out2];
            colsum.fill(0);
            for p in 0..d2.input.1 {
                for (c, &w) in colsum.iter_mut().zip(d2.kernel_row_i8(p, out2)) {
                    *c += (w as i8) as i32;
                }
            }
        }
        Ok(Engine {
            model,
            layout,
            scratch,
            kernel: Kernel::best(),
        })
    }

    /// Runs with `kernel` instead of [`Kernel::best`] (tests and benchmarks force each in
    /// turn; all give the same outputs). A kernel this CPU cannot run falls back to one it can.
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// The kernel the engine runs with.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Scratch values used.
    pub fn scratch_len(&self) -> usize {
        self.layout.total
    }

    /// Runs the model on `grid`; bit-identical to [`run_naive`].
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
        let mut head_rows = 1;
        if let Some((kernel, _, rows)) = lay.patterns {
            head_rows = rows;
            let d2 = &layers[2];
            let out2 = d2.output.1;
            let (tables, s) = pre.split_at_mut(lay.s);
            let s = &mut s[..out2 << kernel];
            s.fill(0);
            // S[q] sums the weight rows of the positions whose window shows pattern q: one
            // pass over the positions gathers each pattern's rows, which the kernel adds two
            // at a time.
            let mut rows = [[0u32; CHUNK]; MAX_PATTERNS];
            let mut count = [0usize; MAX_PATTERNS];
            let ones = [1i16; CHUNK];
            let (weights, patterns) = (d2.kernel_i8(), 1usize << kernel);
            let mut add = |pat: usize, rows: &[u32]| {
                let sq = &mut s[pat * out2..(pat + 1) * out2];
                add_rows(self.kernel, sq, weights, out2, rows, &ones[..rows.len()]);
            };
            for p in 0..d2.input.1 {
                let pat = (0..kernel).fold(0, |pat, j| pat | (grid.bit(p + j) as usize) << j);
                if pat == 0 {
                    continue;
                }
                if patterns > MAX_PATTERNS {
                    add(pat, &[p as u32]);
                    continue;
                }
                rows[pat][count[pat]] = p as u32;
                count[pat] += 1;
                if count[pat] == CHUNK {
                    add(pat, &rows[pat]);
                    count[pat] = 0;
                }
            }
            for pat in 1..patterns.min(MAX_PATTERNS) {
                add(pat, &rows[pat][..count[pat]]);
            }
            let (s0, others) = s.split_at_mut(out2);
            s0.copy_from_slice(&tables[lay.colsum..lay.colsum + out2]);
            for sq in others.chunks_exact(out2) {
                for (a, &b) in s0.iter_mut().zip(sq) {
                    *a -= b;
                }
            }
        }
        if let Some(f) = lay.flatten {
            let fd = &layers[f + 1];
            for (o, v) in acc[..fd.output.1].iter_mut().enumerate() {
                *v = fd.bq(o);
            }
        }
        let head = &layers[lay.tail - 1];
        let hq = quant(head, lay.tail - 1)?;
        for i in 0..head_rows {
            let no = head.output.1;
            for (o, v) in row_a[..no].iter_mut().enumerate() {
                *v = head.bq(o);
            }
            match lay.patterns {
                None => {
                    let set = grid.ones().map(|bit| (bit, 255));
                    accumulate(self.kernel, head, &mut row_a[..no], set);
                }
                Some((kernel, _, _)) => {
                    for pat in 0..1usize << kernel {
                        let d = pre[lay.table + (i << kernel) + pat] - hq.input_zero_point;
                        let sq = &pre[lay.s + pat * no..lay.s + (pat + 1) * no];
                        add_scaled(self.kernel, &mut row_a[..no], d, sq);
                    }
                }
            }
            finish_all(self.kernel, head, hq, &mut row_a[..no]);
            let mut width = no;
            let tail_end = lay.flatten.unwrap_or(layers.len());
            for (k, l) in layers[lay.tail..tail_end].iter().enumerate() {
                dense_row(
                    self.kernel,
                    l,
                    quant(l, lay.tail + k)?,
                    &row_a[..width],
                    row_b,
                );
                width = l.output.1;
                row_a[..width].copy_from_slice(&row_b[..width]);
            }
            if let Some(f) = lay.flatten {
                let fd = &layers[f + 1];
                let q = quant(fd, f + 1)?;
                let fo = fd.output.1;
                let z = q.input_zero_point;
                let inputs = row_a[..width].iter().enumerate();
                accumulate(
                    self.kernel,
                    fd,
                    &mut acc[..fo],
                    inputs.map(|(c, &x)| (i * width + c, x - z)),
                );
            }
        }
        let width;
        if let Some(f) = lay.flatten {
            let fd = &layers[f + 1];
            let q = quant(fd, f + 1)?;
            let mut wd = fd.output.1;
            row_a[..wd].copy_from_slice(&acc[..wd]);
            finish_all(self.kernel, fd, q, &mut row_a[..wd]);
            for (k, l) in layers[f + 2..].iter().enumerate() {
                dense_row(self.kernel, l, quant(l, f + 2 + k)?, &row_a[..wd], row_b);
                wd = l.output.1;
                row_a[..wd].copy_from_slice(&row_b[..wd]);
            }
            width = wd;
        } else {
            // Without Flatten the tail already ran inside the row loop (one row).
            width = model.outputs();
        }
        let (scale, zp) = output_params(model);
        for (o, &v) in out.iter_mut().zip(&row_a[..width.min(model.outputs())]) {
            *o = scale * (v - zp) as f32;
        }
        Ok(())
    }
}
