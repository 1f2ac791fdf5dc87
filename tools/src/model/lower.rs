//! Source model → `.tgm`: BatchNorm folded, Dropout and Reshapes removed (they only relabel the
//! row-major activation; see `Layout`), and a linear per-row Dense before `Flatten + Dense` fused
//! into it. All folding is done in `f64`.
//!
//! BatchNorm folds into the layer before it when that layer is linear (the CNN's Dense 207 and
//! Dense 100); when a non-linear activation sits in between, it folds into the Dense after it
//! instead: `W' = diag(a) W`, `b' = b + cᵀW` with `a = γ / sqrt(σ² + ε)` and `c = β − μ a`.
//! After a ReLU (the MLP's `Dense 200 relu → BatchNorm`) the magnitude `|a|` still goes into
//! the layer before, since `relu(|a| z) = |a| relu(z)`, and only its sign and the shift into the
//! Dense after. All are exact in real arithmetic; the split matters for int8: `|a|` scales the
//! earlier layer's output channels, which per-channel weight scales absorb, whereas in the later
//! Dense it would scale input rows — by ~30 for units that barely fire (σ² ≈ 0) — and coarsen
//! every weight of each channel (mean |int8 − f32| 0.025 → 0.003 on a trained MLP).

use anyhow::{Result, bail};
use trajguide_core::nn::{Activation, LayerKind};

use super::source::{SourceLayer, SourceModel};
pub use super::tgm::encode;

/// A lowered layer owning its weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Lowered {
    /// Kind.
    pub kind: LayerKind,
    /// Activation.
    pub activation: Activation,
    /// Kernel in the core layout.
    pub kernel: Vec<f32>,
    /// Bias.
    pub bias: Vec<f32>,
}

/// The activation between two layers: its shape as the core lays it out, and the Keras shape
/// it holds. The core's input is the flat grid, (1, inputs); a Reshape changes only the Keras
/// shape (row-major data do not move), so the core can compute on it again once a Flatten, or a
/// Reshape back, makes the two agree. A channels-last Conv1D on a (steps, 1) activation is the
/// core's Conv1d with its output transposed: the Flatten after it leaves the Keras features in
/// another order, which the next Dense absorbs by permuting its kernel rows.
struct Layout {
    core: (usize, usize),
    keras: (usize, usize),
    /// The core holds the Keras activation transposed.
    transposed: bool,
    /// After flattening a transposed (steps, filters): the next Dense's rows are in core order
    /// `f * steps + s`, the Keras order is `s * filters + f`.
    permuted: Option<(usize, usize)>,
}

impl Layout {
    /// Checks that the core computes on the Keras activation itself.
    fn computes(&self, what: &str) -> Result<()> {
        if self.transposed || self.permuted.is_some() {
            bail!(
                "{what}: a channels-last Conv1D on a (steps, 1) input must be followed by \
                 Flatten and Dense"
            );
        }
        if self.core != self.keras {
            bail!(
                "{what}: receives the Keras shape {:?}, which the core holds as {:?}: after a \
                 Reshape only a Flatten, another Reshape, a channels_first Conv1D on (1, n) or a \
                 channels-last one on (n, 1) may follow",
                self.keras,
                self.core
            );
        }
        Ok(())
    }

    fn set(&mut self, shape: (usize, usize)) {
        self.core = shape;
        self.keras = shape;
    }
}

/// Lowers a source model to core layers.
pub fn lower(model: &SourceModel) -> Result<Vec<Lowered>> {
    let mut out: Vec<Lowered> = Vec::new();
    let mut at = Layout {
        core: (1, model.inputs),
        keras: (1, model.inputs),
        transposed: false,
        permuted: None,
    };
    // A BatchNorm waiting for the next Dense: (scale a, shift c).
    let mut pending: Option<(Vec<f64>, Vec<f64>)> = None;
    // Whether the last lowered layer may still take a BatchNorm (linear, nothing after it).
    let mut foldable = false;
    // Whether the last lowered layer is a ReLU Dense with nothing after it.
    let mut relu_last = false;
    for (i, l) in model.layers.iter().enumerate() {
        let what = format!("layer {i} ({})", l.describe());
        if pending.is_some()
            && !matches!(l, SourceLayer::Dense { .. } | SourceLayer::Dropout { .. })
        {
            bail!("{what}: a BatchNorm after a non-linear layer must be followed by a Dense");
        }
        match l {
            SourceLayer::Dropout { .. } => continue,
            SourceLayer::Reshape { shape: s } => {
                let (r, c) = *s;
                if at.transposed || at.permuted.is_some() {
                    at.computes(&what)?; // refused: the core holds the features in another order
                }
                if r.checked_mul(c) != Some(at.keras.0 * at.keras.1) {
                    bail!("{what}: cannot reshape {:?} to {s:?}", at.keras);
                }
                at.keras = (r, c);
                continue;
            }
            SourceLayer::Dense {
                inputs,
                outputs,
                kernel,
                bias,
                activation,
                ..
            } => {
                let permuted = at.permuted.take();
                at.computes(&what)?;
                if *inputs != at.keras.1 {
                    bail!("{what}: expects {inputs} inputs, receives {}", at.keras.1);
                }
                let (mut k, mut b): (Vec<f64>, Vec<f64>) = (
                    kernel.iter().map(|&v| v as f64).collect(),
                    bias.iter().map(|&v| v as f64).collect(),
                );
                if let Some((a, c)) = pending.take() {
                    for i in 0..*inputs {
                        for o in 0..*outputs {
                            b[o] += c[i] * k[i * outputs + o];
                            k[i * outputs + o] *= a[i];
                        }
                    }
                }
                if let Some((steps, filters)) = permuted {
                    k = permute_rows(&k, *outputs, steps, filters);
                }
                out.push(Lowered {
                    kind: LayerKind::Dense {
                        inputs: *inputs as u32,
                        outputs: *outputs as u32,
                    },
                    activation: *activation,
                    kernel: k.iter().map(|&v| v as f32).collect(),
                    bias: b.iter().map(|&v| v as f32).collect(),
                });
                at.set((at.core.0, *outputs));
            }
            SourceLayer::Conv1d {
                size,
                channels,
                filters,
                kernel,
                bias,
                activation,
                channels_first,
                ..
            } => {
                let (rows, cols) = at.keras;
                if *size == 0 || *size > rows.max(cols) {
                    bail!("{what}: kernel size {size} does not fit {:?}", at.keras);
                }
                let kind = if *channels_first {
                    at.computes(&what)?;
                    if rows != 1 || *channels != 1 || *size > cols {
                        bail!(
                            "{what}: channels-first convolution needs a 1-channel input, got {:?}",
                            at.keras
                        );
                    }
                    at.set((*filters, cols + 1 - size));
                    LayerKind::Conv1d {
                        kernel: *size as u32,
                        filters: *filters as u32,
                    }
                } else if at.core == (1, rows) && cols == 1 && *channels == 1 && !at.transposed {
                    // Keras (steps, 1) is the core's (1, steps): the same convolution, with the
                    // (steps', filters) output held as (filters, steps').
                    at.core = (*filters, rows + 1 - size);
                    at.keras = (rows + 1 - size, *filters);
                    at.transposed = true;
                    LayerKind::Conv1d {
                        kernel: *size as u32,
                        filters: *filters as u32,
                    }
                } else {
                    at.computes(&what)?;
                    if *size != 1 || *channels != cols {
                        bail!(
                            "{what}: channels-last convolutions are supported with kernel size 1, \
                             or on a (steps, 1) input"
                        );
                    }
                    at.set((rows, *filters));
                    LayerKind::Dense {
                        inputs: *channels as u32,
                        outputs: *filters as u32,
                    }
                };
                // Keras [size][in][filters] with in = 1, or size = 1: already the core layout.
                out.push(Lowered {
                    kind,
                    activation: *activation,
                    kernel: kernel.clone(),
                    bias: bias.clone(),
                });
            }
            SourceLayer::MaxPool { pool } => {
                at.computes(&what)?;
                let rows = at.keras.0;
                if *pool == 0 || *pool > rows {
                    bail!("{what}: cannot pool {pool} of {rows} rows");
                }
                at.set((rows / pool, at.keras.1));
                out.push(Lowered {
                    kind: LayerKind::MaxPoolRows { pool: *pool as u32 },
                    activation: Activation::Linear,
                    kernel: vec![],
                    bias: vec![],
                });
                foldable = false;
                relu_last = false;
                continue;
            }
            SourceLayer::BatchNorm {
                gamma,
                beta,
                mean,
                variance,
                epsilon,
                ..
            } => {
                // After a permuting Flatten the vectors are in Keras order, as the next Dense's
                // rows are before it permutes them.
                if at.permuted.is_none() {
                    at.computes(&what)?;
                }
                let n = gamma.len();
                let cols = at.keras.1;
                if n != cols || beta.len() != n || mean.len() != n || variance.len() != n {
                    bail!("{what}: {n} features do not match the last axis ({cols})");
                }
                if let Some(j) = (0..n).find(|&j| {
                    let v = variance[j] as f64 + *epsilon as f64;
                    v.is_nan() || v <= 0.0
                }) {
                    bail!(
                        "{what}: variance {} plus epsilon {epsilon} of feature {j} is not positive",
                        variance[j]
                    );
                }
                let a: Vec<f64> = (0..n)
                    .map(|j| gamma[j] as f64 / (variance[j] as f64 + *epsilon as f64).sqrt())
                    .collect();
                let c: Vec<f64> = (0..n)
                    .map(|j| beta[j] as f64 - mean[j] as f64 * a[j])
                    .collect();
                match out.last_mut() {
                    Some(prev) if foldable && matches!(prev.kind, LayerKind::Dense { .. }) => {
                        let no = prev.bias.len();
                        for (idx, w) in prev.kernel.iter_mut().enumerate() {
                            *w = (*w as f64 * a[idx % no]) as f32;
                        }
                        for (o, b) in prev.bias.iter_mut().enumerate() {
                            *b = (*b as f64 * a[o] + c[o]) as f32;
                        }
                    }
                    Some(prev) if relu_last => {
                        let no = prev.bias.len();
                        for (idx, w) in prev.kernel.iter_mut().enumerate() {
                            *w = (*w as f64 * a[idx % no].abs()) as f32;
                        }
                        for (o, b) in prev.bias.iter_mut().enumerate() {
                            *b = (*b as f64 * a[o].abs()) as f32;
                        }
                        let sign = a
                            .iter()
                            .map(|&v| if v < 0.0 { -1.0 } else { 1.0 })
                            .collect();
                        pending = Some((sign, c));
                    }
                    _ => pending = Some((a, c)),
                }
                foldable = false;
                relu_last = false;
                continue;
            }
            SourceLayer::Flatten => {
                let (rows, cols) = at.keras;
                if at.transposed {
                    at.permuted = Some((rows, cols));
                    at.transposed = false;
                }
                if at.core.0 > 1 {
                    out.push(Lowered {
                        kind: LayerKind::Flatten,
                        activation: Activation::Linear,
                        kernel: vec![],
                        bias: vec![],
                    });
                }
                at.set((1, rows * cols));
                foldable = false;
                relu_last = false;
                continue;
            }
        }
        foldable = out
            .last()
            .is_some_and(|l| l.activation == Activation::Linear);
        relu_last = out.last().is_some_and(|l| {
            l.activation == Activation::Relu && matches!(l.kind, LayerKind::Dense { .. })
        });
    }
    if pending.is_some() {
        bail!("the model ends in a BatchNorm that follows a non-linear layer");
    }
    if at.transposed || at.permuted.is_some() {
        bail!("the model ends in a channels-last Conv1D's output: only a Dense may follow it");
    }
    fuse_consecutive_dense(&mut out);
    fuse_linear_before_flatten(&mut out);
    // A NaN or infinite weight (in the source, or from folding) makes every output useless.
    for (i, l) in out.iter().enumerate() {
        if let Some(x) = l.kernel.iter().chain(&l.bias).find(|x| !x.is_finite()) {
            bail!("converted layer {i}: weight {x} is not finite");
        }
    }
    Ok(out)
}

/// A Dense kernel `[steps * filters][outputs]` with its rows taken from Keras order
/// `s * filters + f` to the core's `f * steps + s`.
fn permute_rows(k: &[f64], outputs: usize, steps: usize, filters: usize) -> Vec<f64> {
    let mut p = vec![0.0; k.len()];
    for s in 0..steps {
        for f in 0..filters {
            let (from, to) = ((s * filters + f) * outputs, (f * steps + s) * outputs);
            p[to..to + outputs].copy_from_slice(&k[from..from + outputs]);
        }
    }
    p
}

/// A linear `Dense(a → b)` followed by `Dense(b → c)` becomes one `Dense(a → c)` with
/// `W = W1 W2`, `bias = b1 W2 + b2`, when that has fewer weights (the CNN's Dense 207 + BatchNorm
/// followed by its kernel-1 Conv1D: 232,561 weights become 102,300).
fn fuse_consecutive_dense(layers: &mut Vec<Lowered>) {
    let mut i = 0;
    while i + 1 < layers.len() {
        let (
            LayerKind::Dense {
                inputs: a,
                outputs: b,
            },
            LayerKind::Dense {
                inputs: b2,
                outputs: c,
            },
        ) = (layers[i].kind, layers[i + 1].kind)
        else {
            i += 1;
            continue;
        };
        let (a, b, c) = (a as usize, b as usize, c as usize);
        if layers[i].activation != Activation::Linear || b != b2 as usize || a * c > a * b + b * c {
            i += 1;
            continue;
        }
        let (w1, b1) = (&layers[i].kernel, &layers[i].bias);
        let (w2, bias2) = (&layers[i + 1].kernel, &layers[i + 1].bias);
        let mut w = vec![0f64; a * c];
        for r in 0..a {
            for m in 0..b {
                let x = w1[r * b + m] as f64;
                for (o, &y) in w2[m * c..(m + 1) * c].iter().enumerate() {
                    w[r * c + o] += x * y as f64;
                }
            }
        }
        let mut bias: Vec<f64> = bias2.iter().map(|&v| v as f64).collect();
        for m in 0..b {
            for (o, &y) in w2[m * c..(m + 1) * c].iter().enumerate() {
                bias[o] += b1[m] as f64 * y as f64;
            }
        }
        layers[i + 1] = Lowered {
            kind: LayerKind::Dense {
                inputs: a as u32,
                outputs: c as u32,
            },
            activation: layers[i + 1].activation,
            kernel: w.iter().map(|&v| v as f32).collect(),
            bias: bias.iter().map(|&v| v as f32).collect(),
        };
        layers.remove(i);
    }
}

/// `Dense(C → C', linear)` per row, `Flatten`, `Dense(R·C' → O)` becomes `Flatten`,
/// `Dense(R·C → O)` with `W'[(r, c)] = Σ_c' D[c][c'] W[(r, c')]` and `b' = b + Σ_(r, c') d[c'] W[(r, c')]`.
fn fuse_linear_before_flatten(layers: &mut Vec<Lowered>) {
    let mut i = 0;
    while i + 2 < layers.len() {
        let fusable = matches!(layers[i].kind, LayerKind::Dense { .. })
            && layers[i].activation == Activation::Linear
            && layers[i + 1].kind == LayerKind::Flatten
            && matches!(layers[i + 2].kind, LayerKind::Dense { .. })
            && i > 0;
        if !fusable {
            i += 1;
            continue;
        }
        let (
            LayerKind::Dense {
                inputs: c_in,
                outputs: c_out,
            },
            LayerKind::Dense {
                inputs: flat,
                outputs: o,
            },
        ) = (layers[i].kind, layers[i + 2].kind)
        else {
            unreachable!("checked above")
        };
        let (c_in, c_out, flat, o) = (c_in as usize, c_out as usize, flat as usize, o as usize);
        let rows = flat / c_out;
        let (d, dbias) = (&layers[i].kernel, &layers[i].bias);
        let (w, wbias) = (&layers[i + 2].kernel, &layers[i + 2].bias);
        let mut nk = vec![0f64; rows * c_in * o];
        let mut nb: Vec<f64> = wbias.iter().map(|&v| v as f64).collect();
        for r in 0..rows {
            for cp in 0..c_out {
                let wrow = &w[(r * c_out + cp) * o..(r * c_out + cp + 1) * o];
                for (k, &wv) in wrow.iter().enumerate() {
                    nb[k] += dbias[cp] as f64 * wv as f64;
                }
                for c in 0..c_in {
                    let dv = d[c * c_out + cp] as f64;
                    for (k, &wv) in wrow.iter().enumerate() {
                        nk[(r * c_in + c) * o + k] += dv * wv as f64;
                    }
                }
            }
        }
        let fused = Lowered {
            kind: LayerKind::Dense {
                inputs: (rows * c_in) as u32,
                outputs: o as u32,
            },
            activation: layers[i + 2].activation,
            kernel: nk.iter().map(|&v| v as f32).collect(),
            bias: nb.iter().map(|&v| v as f32).collect(),
        };
        layers[i + 2] = fused;
        layers.remove(i);
    }
}
