//! The MLP's first Dense layer over a binary input as one candle op: the product of a row of
//! 0/1 values with the kernel is the sum of the kernel rows of the set bits, as the inference
//! engines already compute it (`docs/networks.md`).
//!
//! Forward, each output row adds the kernel rows of its set bits (about a tenth of the 1024);
//! backward, the kernel's gradient adds each output gradient row into the rows of the bits that
//! were set (`xᵀ · dy` without the zeros). The input gets no gradient: it is data. The bias is
//! added by an ordinary candle op, so it keeps its own gradient.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// The op; built per batch from the set bits of each row.
pub struct BinaryDense {
    /// Per row, the indices of its set inputs.
    bits: Vec<Vec<u16>>,
    inputs: usize,
}

impl BinaryDense {
    /// For a (rows, inputs) batch of 0.0 / 1.0 values (row-major); `None` when a value is
    /// neither, or a row is wider than `u16` indices reach.
    pub fn new(values: &[f32], inputs: usize) -> Option<BinaryDense> {
        if inputs == 0 || inputs > usize::from(u16::MAX) + 1 || !values.len().is_multiple_of(inputs)
        {
            return None;
        }
        let mut bits = Vec::with_capacity(values.len() / inputs);
        for row in values.chunks_exact(inputs) {
            let mut set = Vec::new();
            for (j, &v) in row.iter().enumerate() {
                if v == 1.0 {
                    set.push(j as u16);
                } else if v != 0.0 {
                    return None;
                }
            }
            bits.push(set);
        }
        Some(BinaryDense { bits, inputs })
    }
}

impl CustomOp1 for BinaryDense {
    fn name(&self) -> &'static str {
        "trajguide-binary-dense"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("binary-dense: the kernel must be contiguous")
        };
        let (rows, outputs) = layout.shape().dims2()?;
        if rows != self.inputs {
            candle_core::bail!(
                "binary-dense: the kernel has {rows} rows, not {}",
                self.inputs
            );
        }
        let kernel = &storage.as_slice::<f32>()?[start..end];
        let mut out = vec![0f32; self.bits.len() * outputs];
        for (set, y) in self.bits.iter().zip(out.chunks_exact_mut(outputs)) {
            for &j in set {
                let k = &kernel[usize::from(j) * outputs..][..outputs];
                for (y, k) in y.iter_mut().zip(k) {
                    *y += k;
                }
            }
        }
        Ok((
            CpuStorage::F32(out),
            Shape::from((self.bits.len(), outputs)),
        ))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (rows, outputs) = arg.dims2()?;
        let grad = grad_res.flatten_all()?.to_vec1::<f32>()?;
        let mut d = vec![0f32; rows * outputs];
        for (set, g) in self.bits.iter().zip(grad.chunks_exact(outputs)) {
            for &j in set {
                let dk = &mut d[usize::from(j) * outputs..][..outputs];
                for (dk, g) in dk.iter_mut().zip(g) {
                    *dk += g;
                }
            }
        }
        Ok(Some(Tensor::from_vec(d, (rows, outputs), arg.device())?))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    /// A batch of `rows` x `inputs` bits, about one in `every` set.
    fn bits(rows: usize, inputs: usize, every: u64, seed: u64) -> Vec<f32> {
        let mut rng = crate::data::Rng::new(seed);
        (0..rows * inputs)
            .map(|_| f32::from(rng.next_u64().is_multiple_of(every)))
            .collect()
    }

    #[test]
    fn forward_and_kernel_gradient_equal_the_matmul() {
        let dev = Device::Cpu;
        let (rows, inputs, outputs) = (7, 64, 5);
        let x = bits(rows, inputs, 4, 3);
        let mut rng = crate::data::Rng::new(9);
        let w: Vec<f32> = (0..inputs * outputs)
            .map(|_| rng.uniform() * 2.0 - 1.0)
            .collect();
        let target: Vec<f32> = (0..rows * outputs).map(|_| rng.uniform()).collect();
        let target = Tensor::from_vec(target, (rows, outputs), &dev).unwrap();
        let run = |fused: bool| {
            let k =
                Var::from_tensor(&Tensor::from_vec(w.clone(), (inputs, outputs), &dev).unwrap())
                    .unwrap();
            let xt = Tensor::from_vec(x.clone(), (rows, inputs), &dev).unwrap();
            let y = if fused {
                k.as_tensor()
                    .apply_op1(BinaryDense::new(&x, inputs).unwrap())
                    .unwrap()
            } else {
                xt.matmul(k.as_tensor()).unwrap()
            };
            // A loss that weights every output differently, so every gradient entry counts.
            let loss = y.sub(&target).unwrap().sqr().unwrap().sum_all().unwrap();
            let g = loss.backward().unwrap();
            let dk = g.get(k.as_tensor()).unwrap().flatten_all().unwrap();
            (
                y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                dk.to_vec1::<f32>().unwrap(),
            )
        };
        let (y0, d0) = run(false);
        let (y1, d1) = run(true);
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-5);
        assert!(close(&y0, &y1), "{y0:?}\n{y1:?}");
        assert!(close(&d0, &d1), "{d0:?}\n{d1:?}");
        // Rows of unset bits get no gradient; some rows have set bits, so not all is zero.
        assert!(d1.iter().any(|&v| v != 0.0));
    }

    #[test]
    fn values_other_than_zero_and_one_are_refused() {
        assert!(BinaryDense::new(&[0.0, 1.0, 0.5, 0.0], 2).is_none());
        assert!(BinaryDense::new(&[0.0, 1.0, 1.0], 2).is_none());
        assert!(BinaryDense::new(&[0.0, 1.0, 1.0, 0.0], 2).is_some());
    }
}
