//! The CNN's first block — Conv1D (307 filters, kernel 3, softsign), Dropout 0.2 and MaxPool 3
//! over the filters — and the Dense 1022 → 207 after it, computed per 3-bit input pattern.
//!
//! Each valid position sees 3 input bits, so its 307 convolution outputs are one of 8 rows of a
//! table `T = P · W + b` (`P` the 8 bit patterns, 8 x 3). The table is an ordinary candle tensor
//! (so `W` and `b` get their gradients through it). [`PatternPool`] applies softsign, the
//! dropout and the pooling to the *table* — (batch, 102, 8) values instead of (batch, 102, 1022)
//! — and in the backward pass adds each pooled gradient to the entry that won the max. The
//! Dense after it then needs only, per row, the sum of its weight rows over the positions of
//! each pattern ([`one_hot`] times the kernel): `Σ_p pooled[r, pat(p)] · K[p] = Σ_k T[r, k] ·
//! S[k]`, with `S[k] = Σ_{p : pat(p) = k} K[p]`.
//!
//! **Decision: the dropout after the convolution drops whole filters per row** (a filter's
//! output at every position of one training row, as Keras's `SpatialDropout1D` does), not
//! single values. The pooled value then stays a function of the 3-bit pattern, which is what
//! makes the shortcut possible; per-value dropout made an epoch about 90 times the MLP's
//! (`BENCHMARKS.md`). The trained function and the exported model are unchanged: dropout is
//! off outside training, and Keras's layers are the same.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// Positions of a valid kernel-3 convolution over 1024 inputs.
pub const POSITIONS: usize = 1022;
/// Convolution filters.
pub const FILTERS: usize = 307;
/// Pooled rows (groups of 3 filters; the last filter is dropped).
pub const ROWS: usize = 102;

/// The 8 x 3 matrix of bit patterns: row `p` holds bits 0, 1, 2 of `p`, i.e. the inputs at
/// positions `j`, `j + 1`, `j + 2` of pattern `p`.
pub fn patterns_matrix() -> Vec<f32> {
    (0..8)
        .flat_map(|p| (0..3).map(move |k| ((p >> k) & 1) as f32))
        .collect()
}

/// The pattern index of each position of each row of `pixels` (`rows * 1024` values of 0/1).
pub fn patterns(pixels: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels.len() / 1024 * POSITIONS);
    for row in pixels.chunks_exact(1024) {
        for j in 0..POSITIONS {
            let bit = |k: usize| u8::from(row[j + k] > 0.5) << k;
            out.push(bit(0) | bit(1) | bit(2));
        }
    }
    out
}

/// (batch, 8, 1022): 1 where position `p` of a row has pattern `k`, else 0.
pub fn one_hot(patterns: &[u8], batch: usize) -> Vec<f32> {
    let mut out = vec![0f32; batch * 8 * POSITIONS];
    for (b, pats) in patterns.chunks_exact(POSITIONS).take(batch).enumerate() {
        for (p, &k) in pats.iter().enumerate() {
            out[(b * 8 + usize::from(k)) * POSITIONS + p] = 1.0;
        }
    }
    out
}

/// A dropout mask for `batch` rows: each (row, filter) kept with probability `1 - rate`.
pub fn filter_mask(rng: &mut crate::data::Rng, batch: usize, rate: f32) -> Vec<bool> {
    (0..batch * FILTERS)
        .map(|_| rng.uniform() >= rate)
        .collect()
}

/// The op on the (8, 307) table: (batch, 102, 8) pooled values per pattern; built per batch.
pub struct PatternPool {
    batch: usize,
    /// Kept filters per row, or `None` outside training.
    keep: Option<Vec<bool>>,
    scale: f32,
    /// Which of the 3 filters won each pooled value (3: a dropped zero won; no gradient).
    winners: Mutex<Vec<u8>>,
}

impl PatternPool {
    /// For a batch of `batch` rows; `keep` as from [`filter_mask`] with `rate`.
    pub fn new(batch: usize, keep: Option<Vec<bool>>, rate: f32) -> PatternPool {
        PatternPool {
            batch,
            scale: if keep.is_some() {
                1.0 / (1.0 - rate)
            } else {
                1.0
            },
            keep,
            winners: Mutex::new(Vec::new()),
        }
    }

    fn kept(&self, b: usize, f: usize) -> bool {
        self.keep.as_ref().is_none_or(|k| k[b * FILTERS + f])
    }
}

fn softsign(x: f32) -> f32 {
    x / (1.0 + x.abs())
}

impl CustomOp1 for PatternPool {
    fn name(&self) -> &'static str {
        "trajguide-pattern-pool"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("pattern-pool: the table must be contiguous")
        };
        let table = &storage.as_slice::<f32>()?[start..end];
        if table.len() != 8 * FILTERS {
            candle_core::bail!("pattern-pool: the table must be 8 x {FILTERS}");
        }
        let soft: Vec<f32> = table.iter().map(|&t| softsign(t) * self.scale).collect();
        let mut out = vec![0f32; self.batch * ROWS * 8];
        let mut winners = vec![0u8; out.len()];
        for b in 0..self.batch {
            for r in 0..ROWS {
                for k in 0..8 {
                    let (mut best, mut win) = (f32::NEG_INFINITY, 3u8);
                    for i in 0..3 {
                        let f = 3 * r + i;
                        let (v, w) = if self.kept(b, f) {
                            (soft[k * FILTERS + f], i as u8)
                        } else {
                            (0.0, 3)
                        };
                        if v > best {
                            (best, win) = (v, w);
                        }
                    }
                    let o = (b * ROWS + r) * 8 + k;
                    out[o] = best;
                    winners[o] = win;
                }
            }
        }
        *self
            .winners
            .lock()
            .map_err(|_| candle_core::Error::msg("poisoned"))? = winners;
        Ok((CpuStorage::F32(out), Shape::from((self.batch, ROWS, 8))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let table = arg.flatten_all()?.to_vec1::<f32>()?;
        let grad = grad_res.flatten_all()?.to_vec1::<f32>()?;
        let winners = self
            .winners
            .lock()
            .map_err(|_| candle_core::Error::msg("poisoned"))?;
        let mut d = vec![0f64; 8 * FILTERS];
        for b in 0..self.batch {
            for r in 0..ROWS {
                for k in 0..8 {
                    let o = (b * ROWS + r) * 8 + k;
                    let w = winners[o];
                    if w < 3 {
                        d[k * FILTERS + 3 * r + w as usize] += f64::from(grad[o]);
                    }
                }
            }
        }
        let dt: Vec<f32> = d
            .iter()
            .zip(&table)
            .map(|(&g, &t)| (g * f64::from(self.scale) / f64::from((1.0 + t.abs()).powi(2))) as f32)
            .collect();
        Ok(Some(Tensor::from_vec(dt, (8, FILTERS), arg.device())?))
    }
}

/// The block and the Dense after it: (batch, 102, 207) from the table (8, 307), the rows'
/// [`one_hot`] patterns (batch, 8, 1022) and the Dense's kernel (1022, 207) and bias (207).
pub fn conv_pool_dense(
    table: &Tensor,
    one_hot: &Tensor,
    kernel: &Tensor,
    bias: &Tensor,
    keep: Option<Vec<bool>>,
    rate: f32,
) -> Result<Tensor> {
    let batch = one_hot.dim(0)?;
    let pooled = table.apply_op1(PatternPool::new(batch, keep, rate))?; // (b, 102, 8)
    // One 2-D product over all rows (its kernel gradient is one product too): (b, 8, 207).
    let sums = one_hot
        .reshape((batch * 8, POSITIONS))?
        .matmul(kernel)?
        .reshape((batch, 8, ()))?;
    super::rows::add(&pooled.matmul(&sums)?, bias)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    /// The three layers and the Dense written out with candle's own ops (convolution as shifted
    /// products, softsign, a dropout mask over whole filters, reshape and max, a product with
    /// the kernel): the reference for [`conv_pool_dense`].
    fn written_out(
        x: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        dense: (&Tensor, &Tensor),
        keep: Option<&[bool]>,
    ) -> Tensor {
        let b = x.dim(0).unwrap();
        let cols = Tensor::stack(
            &[
                x.narrow(1, 0, POSITIONS).unwrap(),
                x.narrow(1, 1, POSITIONS).unwrap(),
                x.narrow(1, 2, POSITIONS).unwrap(),
            ],
            2,
        )
        .unwrap();
        let c = cols
            .broadcast_matmul(w)
            .unwrap()
            .broadcast_add(bias)
            .unwrap();
        let mut h = c.div(&(c.abs().unwrap() + 1.0).unwrap()).unwrap();
        if let Some(keep) = keep {
            let m: Vec<f32> = (0..b * POSITIONS * FILTERS)
                .map(|i| {
                    let (row, f) = (i / (POSITIONS * FILTERS), i % FILTERS);
                    if keep[row * FILTERS + f] { 1.25 } else { 0.0 }
                })
                .collect();
            h = h
                .mul(&Tensor::from_vec(m, h.shape(), x.device()).unwrap())
                .unwrap();
        }
        h.narrow(2, 0, 306)
            .unwrap()
            .reshape((b, POSITIONS, ROWS, 3))
            .unwrap()
            .max(3)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
            .broadcast_matmul(dense.0)
            .unwrap()
            .broadcast_add(dense.1)
            .unwrap()
    }

    fn max_abs(t: &Tensor) -> f32 {
        t.abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    #[test]
    fn per_pattern_block_matches_the_written_out_layers_and_their_gradients() {
        let dev = Device::Cpu;
        let mut rng = crate::data::Rng::new(5);
        let b = 3;
        let px: Vec<f32> = (0..b * 1024)
            .map(|_| f32::from(rng.uniform() < 0.3))
            .collect();
        let x = Tensor::from_vec(px.clone(), (b, 1024), &dev).unwrap();
        let mut values = |n: usize, spread: f32| -> Vec<f32> {
            (0..n).map(|_| (rng.uniform() - 0.5) * spread).collect()
        };
        let (w, bias) = (values(3 * FILTERS, 4.0), values(FILTERS, 1.0));
        let (k, kb) = (values(POSITIONS * 207, 0.2), values(207, 1.0));
        // Weights on the outputs, so the loss gradient differs per output.
        let g = Tensor::from_vec(values(b * ROWS * 207, 1.0), (b, ROWS, 207), &dev).unwrap();
        let var = |v: &[f32], shape: &[usize]| {
            Var::from_tensor(&Tensor::from_vec(v.to_vec(), shape, &dev).unwrap()).unwrap()
        };
        for train in [false, true] {
            let keep = train.then(|| filter_mask(&mut rng, b, 0.2));
            let ra = [
                var(&w, &[3, FILTERS]),
                var(&bias, &[FILTERS]),
                var(&k, &[POSITIONS, 207]),
                var(&kb, &[207]),
            ];
            let reference = written_out(
                &x,
                ra[0].as_tensor(),
                ra[1].as_tensor(),
                (ra[2].as_tensor(), ra[3].as_tensor()),
                keep.as_deref(),
            );
            let fa = ra.clone().map(|v| Var::from_tensor(v.as_tensor()).unwrap());
            let p = Tensor::from_vec(patterns_matrix(), (8, 3), &dev).unwrap();
            let table = p
                .matmul(fa[0].as_tensor())
                .unwrap()
                .broadcast_add(fa[1].as_tensor())
                .unwrap();
            let hot =
                Tensor::from_vec(one_hot(&patterns(&px), b), (b, 8, POSITIONS), &dev).unwrap();
            let fused = conv_pool_dense(
                &table,
                &hot,
                fa[2].as_tensor(),
                fa[3].as_tensor(),
                keep.clone(),
                0.2,
            )
            .unwrap();
            let diff = max_abs(&(&fused - &reference).unwrap());
            let scale = max_abs(&reference);
            assert!(
                diff <= 1e-5 * scale.max(1.0),
                "train={train}: outputs differ by {diff} (scale {scale})"
            );
            let ga = (&reference * &g)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let gb = (&fused * &g)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for (i, what) in ["conv kernel", "conv bias", "dense kernel", "dense bias"]
                .iter()
                .enumerate()
            {
                let (da, db) = (ga.get(&ra[i]).unwrap(), gb.get(&fa[i]).unwrap());
                let scale = max_abs(da);
                let diff = max_abs(&(da - db).unwrap());
                assert!(scale > 0.1, "{what}: no gradient to compare");
                assert!(
                    diff <= 1e-4 * scale,
                    "train={train}: {what} gradients differ by {diff} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn filter_mask_keeps_about_the_right_share() {
        let mut rng = crate::data::Rng::new(9);
        let m = filter_mask(&mut rng, 100, 0.2);
        let share = m.iter().filter(|&&k| k).count() as f64 / m.len() as f64;
        assert!((share - 0.8).abs() < 0.01, "kept share {share}");
    }
}
