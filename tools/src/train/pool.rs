//! The CNN's first block — Conv1D (307 filters, kernel 3, softsign), Dropout 0.2 and MaxPool 3
//! over the filters — as one candle op over the binary input.
//!
//! Each valid position sees 3 input bits, so its 307 convolution outputs are one of 8 rows of a
//! table `T = P · W + b` (`P` the 8 bit patterns, 8 x 3). The table is an ordinary candle tensor
//! (so `W` and `b` get their gradients through it); this op looks the rows up, applies softsign,
//! the dropout mask and the pooling, and in the backward pass adds each pooled gradient to the
//! table entry that won the max. That is the same function and the same gradient as the three
//! layers written out — a max over kept values and the zeros of dropped ones, ties going to the
//! first — without a (batch, 307, 1022) tensor: the slow part of training the CNN naively.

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

/// The op; built per batch.
pub struct ConvPool {
    patterns: Vec<u8>,
    batch: usize,
    /// Kept (not dropped) bits per (row, position, filter), or `None` outside training.
    keep: Option<Vec<u64>>,
    scale: f32,
    /// Which of the 3 filters won each pooled value (3: a dropped zero won; no gradient).
    winners: Mutex<Vec<u8>>,
}

impl ConvPool {
    /// For a batch of `batch` rows with their [`patterns`]; `keep` as from [`dropout_mask`].
    pub fn new(patterns: Vec<u8>, batch: usize, keep: Option<Vec<u64>>, rate: f32) -> ConvPool {
        ConvPool {
            patterns,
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

    fn kept(&self, b: usize, j: usize, f: usize) -> bool {
        self.keep.as_ref().is_none_or(|k| {
            let i = (b * POSITIONS + j) * FILTERS + f;
            k[i / 64] >> (i % 64) & 1 == 1
        })
    }
}

/// A dropout mask for `batch` rows: each bit kept with probability `1 - rate`.
pub fn dropout_mask(rng: &mut crate::data::Rng, batch: usize, rate: f32) -> Vec<u64> {
    let n = batch * POSITIONS * FILTERS;
    let cut = (rate * 65536.0) as u64;
    let mut words = vec![0u64; n.div_ceil(64)];
    for word in &mut words {
        let mut bits = 0u64;
        for q in 0..16 {
            let r = rng.next_u64();
            for s in 0..4 {
                let kept = (r >> (16 * s) & 0xFFFF) >= cut;
                bits |= u64::from(kept) << (q * 4 + s);
            }
        }
        *word = bits;
    }
    words
}

fn softsign(x: f32) -> f32 {
    x / (1.0 + x.abs())
}

impl CustomOp1 for ConvPool {
    fn name(&self) -> &'static str {
        "trajguide-conv-pool"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("conv-pool: the table must be contiguous")
        };
        let table = &storage.as_slice::<f32>()?[start..end];
        if table.len() != 8 * FILTERS {
            candle_core::bail!("conv-pool: the table must be 8 x {FILTERS}");
        }
        let soft: Vec<f32> = table.iter().map(|&t| softsign(t) * self.scale).collect();
        let mut out = vec![0f32; self.batch * ROWS * POSITIONS];
        let mut winners = vec![0u8; out.len()];
        for b in 0..self.batch {
            let pats = &self.patterns[b * POSITIONS..(b + 1) * POSITIONS];
            for r in 0..ROWS {
                let o = (b * ROWS + r) * POSITIONS;
                for (j, &p) in pats.iter().enumerate() {
                    let (mut best, mut win) = (f32::NEG_INFINITY, 3u8);
                    for k in 0..3 {
                        let f = 3 * r + k;
                        let (v, w) = if self.kept(b, j, f) {
                            (soft[p as usize * FILTERS + f], k as u8)
                        } else {
                            (0.0, 3)
                        };
                        if v > best {
                            (best, win) = (v, w);
                        }
                    }
                    out[o + j] = best;
                    winners[o + j] = win;
                }
            }
        }
        *self
            .winners
            .lock()
            .map_err(|_| candle_core::Error::msg("poisoned"))? = winners;
        Ok((
            CpuStorage::F32(out),
            Shape::from((self.batch, ROWS, POSITIONS)),
        ))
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
            let pats = &self.patterns[b * POSITIONS..(b + 1) * POSITIONS];
            for r in 0..ROWS {
                let o = (b * ROWS + r) * POSITIONS;
                for (j, &p) in pats.iter().enumerate() {
                    let w = winners[o + j];
                    if w < 3 {
                        d[p as usize * FILTERS + 3 * r + w as usize] += f64::from(grad[o + j]);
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

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    /// The three layers written out with candle's own ops (convolution as shifted products,
    /// softsign, a dropout mask, reshape and max): the reference for the fused op.
    fn written_out(x: &Tensor, w: &Tensor, bias: &Tensor, keep: Option<&[u64]>) -> Tensor {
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
                    if keep[i / 64] >> (i % 64) & 1 == 1 {
                        1.25
                    } else {
                        0.0
                    }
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
    }

    #[test]
    fn fused_op_matches_the_written_out_layers_and_their_gradients() {
        let dev = Device::Cpu;
        let mut rng = crate::data::Rng::new(5);
        let b = 3;
        let px: Vec<f32> = (0..b * 1024)
            .map(|_| f32::from(rng.uniform() < 0.3))
            .collect();
        let x = Tensor::from_vec(px.clone(), (b, 1024), &dev).unwrap();
        let w: Vec<f32> = (0..3 * FILTERS)
            .map(|_| rng.uniform() * 4.0 - 2.0)
            .collect();
        let bias: Vec<f32> = (0..FILTERS).map(|_| rng.uniform() - 0.5).collect();
        // Weights on the pooled values, so the loss gradient differs per position.
        let g: Vec<f32> = (0..b * ROWS * POSITIONS)
            .map(|_| rng.uniform() - 0.5)
            .collect();
        let g = Tensor::from_vec(g, (b, ROWS, POSITIONS), &dev).unwrap();
        for train in [false, true] {
            let keep = train.then(|| dropout_mask(&mut rng, b, 0.2));
            let wa = Var::from_tensor(&Tensor::from_vec(w.clone(), (3, FILTERS), &dev).unwrap())
                .unwrap();
            let ba =
                Var::from_tensor(&Tensor::from_vec(bias.clone(), FILTERS, &dev).unwrap()).unwrap();
            let reference = written_out(&x, wa.as_tensor(), ba.as_tensor(), keep.as_deref());
            let (wb, bb) = (
                Var::from_tensor(wa.as_tensor()).unwrap(),
                Var::from_tensor(ba.as_tensor()).unwrap(),
            );
            let p = Tensor::from_vec(patterns_matrix(), (8, 3), &dev).unwrap();
            let table = p
                .matmul(wb.as_tensor())
                .unwrap()
                .broadcast_add(bb.as_tensor())
                .unwrap();
            let fused = table
                .apply_op1(ConvPool::new(patterns(&px), b, keep.clone(), 0.2))
                .unwrap();
            let diff = (&fused - &reference)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(diff < 1e-5, "train={train}: outputs differ by {diff}");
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
            for (a, b, what) in [(&wa, &wb, "kernel"), (&ba, &bb, "bias")] {
                let (da, db) = (ga.get(a).unwrap(), gb.get(b).unwrap());
                let scale = da
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap();
                let diff = (da - db)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap();
                assert!(scale > 0.1, "{what}: no gradient to compare");
                assert!(
                    diff <= 1e-4 * scale,
                    "train={train}: {what} gradients differ by {diff} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn dropout_mask_keeps_about_the_right_share() {
        let mut rng = crate::data::Rng::new(9);
        let m = dropout_mask(&mut rng, 2, 0.2);
        let kept: u32 = m.iter().map(|w| w.count_ones()).sum();
        let share = f64::from(kept) / (m.len() * 64) as f64;
        assert!((share - 0.8).abs() < 0.005, "kept share {share}");
    }
}
