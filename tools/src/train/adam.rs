//! Adam as one loop per variable: the same update as candle-nn's `AdamW` with weight decay 0,
//! operation for operation in f32, but without its dozen tensor operations (each allocating a
//! copy of the variable) per variable and step. On the MLP those were most of a training step.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// Adam's settings (Keras's defaults but for the learning rate: `docs/networks.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the square root of the bias-corrected second moment.
    pub eps: f64,
}

/// The optimiser: the variables and their moments.
pub struct Adam {
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    step: i32,
    p: AdamParams,
}

impl Adam {
    /// An optimiser of `vars` (f32), with zero moments.
    pub fn new(vars: Vec<Var>, p: AdamParams) -> Adam {
        let zeros = |var: &Var| vec![0f32; var.elem_count()];
        Adam {
            m: vars.iter().map(zeros).collect(),
            v: vars.iter().map(zeros).collect(),
            vars,
            step: 0,
            p,
        }
    }

    /// Sets the learning rate of the steps that follow.
    pub fn set_lr(&mut self, lr: f64) {
        self.p.lr = lr;
    }

    /// The moments and the step count, to save them.
    pub fn state(&self) -> (&[Vec<f32>], &[Vec<f32>], i32) {
        (&self.m, &self.v, self.step)
    }

    /// Resumes from a saved [`Adam::state`]; the moments must match the variables.
    pub fn restore(&mut self, m: Vec<Vec<f32>>, v: Vec<Vec<f32>>, step: i32) -> Result<()> {
        let fits = |x: &[Vec<f32>]| {
            x.len() == self.vars.len()
                && x.iter()
                    .zip(&self.vars)
                    .all(|(x, var)| x.len() == var.elem_count())
        };
        if !(fits(&m) && fits(&v)) {
            candle_core::bail!("the saved optimiser state does not fit this network");
        }
        (self.m, self.v, self.step) = (m, v, step);
        Ok(())
    }

    /// One update from the gradients of `loss`.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.apply(&grads)
    }

    /// One update from `grads`; variables without a gradient keep their values and moments.
    pub fn apply(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let p = self.p;
        // The scalars as candle's affine ops use them: computed in f64, applied as f32.
        let (b1, b2) = (p.beta1 as f32, p.beta2 as f32);
        let (c1, c2) = ((1.0 - p.beta1) as f32, (1.0 - p.beta2) as f32);
        let scale_m = (1.0 / (1.0 - p.beta1.powi(self.step))) as f32;
        let scale_v = (1.0 / (1.0 - p.beta2.powi(self.step))) as f32;
        let (eps, lr) = (p.eps as f32, p.lr as f32);
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            for (((t, m), v), g) in theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(&g) {
                *m = *m * b1 + g * c1;
                *v = *v * b2 + (g * g) * c2;
                let step = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
                // candle multiplies by `1 - lr * weight_decay` first: 1 here.
                *t = *t * 1.0 - step * lr;
            }
            var.set(&Tensor::from_vec(theta, var.shape(), var.device())?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    use super::*;

    /// Steps of a small regression, by `step` on variables `w` and `b`.
    fn descend(w: &Var, b: &Var, mut step: impl FnMut(&Tensor)) {
        let dev = Device::Cpu;
        let mut rng = crate::data::Rng::new(5);
        for _ in 0..25 {
            let x: Vec<f32> = (0..8 * 6).map(|_| rng.uniform() * 2.0 - 1.0).collect();
            let y: Vec<f32> = (0..8 * 3).map(|_| rng.uniform()).collect();
            let x = Tensor::from_vec(x, (8, 6), &dev).unwrap();
            let y = Tensor::from_vec(y, (8, 3), &dev).unwrap();
            let pred = x
                .matmul(w.as_tensor())
                .unwrap()
                .broadcast_add(b.as_tensor())
                .unwrap();
            step(&pred.sub(&y).unwrap().sqr().unwrap().mean_all().unwrap());
        }
    }

    #[test]
    fn equals_candle_adamw_without_weight_decay() {
        let dev = Device::Cpu;
        let start: Vec<f32> = (0..18).map(|i| (i as f32 * 0.37).sin()).collect();
        let vars = || {
            (
                Var::from_tensor(&Tensor::from_vec(start.clone(), (6, 3), &dev).unwrap()).unwrap(),
                Var::zeros(3, candle_core::DType::F32, &dev).unwrap(),
            )
        };
        let p = AdamParams {
            lr: 3e-2,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
        };
        let (w0, b0) = vars();
        let mut reference = AdamW::new(
            vec![w0.clone(), b0.clone()],
            ParamsAdamW {
                lr: p.lr,
                beta1: p.beta1,
                beta2: p.beta2,
                eps: p.eps,
                weight_decay: 0.0,
            },
        )
        .unwrap();
        descend(&w0, &b0, |loss| reference.backward_step(loss).unwrap());
        let (w1, b1) = vars();
        let mut ours = Adam::new(vec![w1.clone(), b1.clone()], p);
        descend(&w1, &b1, |loss| ours.backward_step(loss).unwrap());
        let flat = |v: &Var| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_eq!(flat(&w0), flat(&w1));
        assert_eq!(flat(&b0), flat(&b1));
        // And they moved: 25 steps of 0.03 leave the start behind.
        assert!(
            flat(&w1)
                .iter()
                .zip(&start)
                .any(|(a, b)| (a - b).abs() > 0.1)
        );
    }
}
