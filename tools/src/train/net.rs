//! The paper's two networks (`docs/networks.md`) in candle, for training on the CPU.
//!
//! Layer for layer what `docs/networks.md` says, with Keras's conventions so that a model trained
//! here is the model the converter and the engines already know:
//! - Dense and Conv1D kernels start Glorot-uniform, biases at zero; BatchNorm starts at
//!   gamma 1, beta 0, moving mean 0, moving variance 1, with momentum 0.99 and epsilon 1e-3,
//!   normalising with the (biased) batch variance in training and the moving statistics otherwise;
//! - Dropout is inverted (kept values are scaled by `1 / (1 - rate)`) and only active in training.
//!
//! The CNN's first convolution, its dropout and the pooling over filters are one op over the
//! 3-bit input patterns ([`super::pool`]), and the MLP's first Dense layer sums the kernel rows
//! of the set bits ([`super::binary`]): the same functions and gradients, far less work.
//!
//! All randomness (initial weights, dropout masks) comes from [`Rng`], so a seed repeats a run.

use candle_core::{DType, Device, Result, Tensor, Var};

use super::{binary, pool, rows};
use crate::data::Rng;

/// Which network.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arch {
    /// The MLP (409,102 Keras parameters).
    Mlp,
    /// The 1D CNN (265,519 Keras parameters).
    Cnn,
}

impl Arch {
    /// `mlp` or `cnn`.
    pub fn name(self) -> &'static str {
        match self {
            Arch::Mlp => "mlp",
            Arch::Cnn => "cnn",
        }
    }
}

/// A Dense or Conv1D layer: `kernel` is (inputs, outputs); `shape` is its Keras layout.
struct Linear {
    name: &'static str,
    kernel: Var,
    bias: Var,
    shape: Vec<usize>,
}

/// BatchNorm over the last axis.
struct Norm {
    name: &'static str,
    gamma: Var,
    beta: Var,
    mean: Tensor,
    variance: Tensor,
}

const MOMENTUM: f64 = 0.99;
const EPSILON: f64 = 1e-3;

/// A network with its weights and BatchNorm statistics.
pub struct Net {
    /// Which architecture.
    pub arch: Arch,
    linears: Vec<Linear>,
    norms: Vec<Norm>,
    rng: Rng,
    device: Device,
}

fn glorot(
    rng: &mut Rng,
    fan_in: usize,
    fan_out: usize,
    rows: usize,
    cols: usize,
    dev: &Device,
) -> Result<Var> {
    let limit = (6.0 / (fan_in + fan_out) as f32).sqrt();
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| (2.0 * rng.uniform() - 1.0) * limit)
        .collect();
    Var::from_tensor(&Tensor::from_vec(v, (rows, cols), dev)?)
}

impl Net {
    /// A freshly initialised network for 1024 inputs.
    pub fn new(arch: Arch, seed: u64) -> Result<Net> {
        let dev = Device::Cpu;
        let mut rng = Rng::new(seed);
        let mut linears = Vec::new();
        let mut dense =
            |rng: &mut Rng, name, i: usize, o: usize, shape: Vec<usize>, conv: usize| {
                // Keras's fans for a Conv1D multiply by the kernel size.
                let (fi, fo) = if conv > 0 {
                    (conv * (i / conv), conv * o)
                } else {
                    (i, o)
                };
                linears.push(Linear {
                    name,
                    kernel: glorot(rng, fi, fo, i, o, &dev)?,
                    bias: Var::zeros(o, DType::F32, &dev)?,
                    shape,
                });
                Ok::<(), candle_core::Error>(())
            };
        let names: &[&'static str] = match arch {
            Arch::Mlp => {
                dense(&mut rng, "dense_0", 1024, 300, vec![1024, 300], 0)?;
                dense(&mut rng, "dense_1", 300, 200, vec![300, 200], 0)?;
                dense(&mut rng, "dense_2", 200, 200, vec![200, 200], 0)?;
                dense(&mut rng, "dense_3", 200, 2, vec![200, 2], 0)?;
                &["bn_0"]
            }
            Arch::Cnn => {
                dense(&mut rng, "conv_0", 3, 307, vec![3, 1, 307], 3)?;
                dense(&mut rng, "dense_0", 1022, 207, vec![1022, 207], 0)?;
                dense(&mut rng, "conv_1", 207, 100, vec![1, 207, 100], 1)?;
                dense(&mut rng, "dense_1", 100, 100, vec![100, 100], 0)?;
                dense(&mut rng, "dense_2", 10200, 2, vec![10200, 2], 0)?;
                &["bn_0", "bn_1"]
            }
        };
        let widths: &[usize] = match arch {
            Arch::Mlp => &[200],
            Arch::Cnn => &[207, 100],
        };
        let norms = names
            .iter()
            .zip(widths)
            .map(|(&name, &n)| {
                Ok(Norm {
                    name,
                    gamma: Var::ones(n, DType::F32, &dev)?,
                    beta: Var::zeros(n, DType::F32, &dev)?,
                    mean: Tensor::zeros(n, DType::F32, &dev)?,
                    variance: Tensor::ones(n, DType::F32, &dev)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Net {
            arch,
            linears,
            norms,
            rng,
            device: dev,
        })
    }

    /// The trainable variables, for the optimiser.
    pub fn vars(&self) -> Vec<Var> {
        let mut v = Vec::new();
        for l in &self.linears {
            v.push(l.kernel.clone());
            v.push(l.bias.clone());
        }
        for n in &self.norms {
            v.push(n.gamma.clone());
            v.push(n.beta.clone());
        }
        v
    }

    /// The device tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn linear(&self, i: usize, x: &Tensor) -> Result<Tensor> {
        // As one 2-D product over all leading axes: its weight gradient is then one product
        // too, not one per batch row summed afterwards.
        let l = &self.linears[i];
        let mut dims = x.dims().to_vec();
        let last = dims.len() - 1;
        let y = x.reshape(((), dims[last]))?.matmul(l.kernel.as_tensor())?;
        let y = rows::add(&y, l.bias.as_tensor())?;
        dims[last] = y.dim(1)?;
        y.reshape(dims)
    }

    /// [`Net::linear`] for a (batch, inputs) tensor of 0.0 / 1.0 values, as one
    /// [`binary::BinaryDense`] op; other values take the plain product.
    fn linear_binary(&self, i: usize, x: &Tensor) -> Result<Tensor> {
        let l = &self.linears[i];
        let values = x.flatten_all()?.to_vec1::<f32>()?;
        match binary::BinaryDense::new(&values, x.dim(1)?) {
            Some(op) => rows::add(&l.kernel.as_tensor().apply_op1(op)?, l.bias.as_tensor()),
            None => self.linear(i, x),
        }
    }

    fn norm(&mut self, i: usize, x: &Tensor, train: bool) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let c = dims[dims.len() - 1];
        let flat = x.reshape(((), c))?;
        let (centred, var) = if train {
            let mean = rows::mean(&flat)?;
            let centred = rows::add(&flat, &mean.neg()?)?;
            let var = rows::mean(&centred.sqr()?)?;
            let n = &mut self.norms[i];
            n.mean = ((&n.mean * MOMENTUM)? + (mean.detach() * (1.0 - MOMENTUM))?)?;
            n.variance = ((&n.variance * MOMENTUM)? + (var.detach() * (1.0 - MOMENTUM))?)?;
            (centred, var)
        } else {
            let n = &self.norms[i];
            (rows::add(&flat, &n.mean.neg()?)?, n.variance.clone())
        };
        let n = &self.norms[i];
        let scale = ((var + EPSILON)?.sqrt()?.recip()? * n.gamma.as_tensor())?;
        let y = rows::add(&rows::mul(&centred, &scale)?, n.beta.as_tensor())?;
        y.reshape(dims)
    }

    fn dropout(&mut self, x: &Tensor, rate: f32, train: bool) -> Result<Tensor> {
        if !train {
            return Ok(x.clone());
        }
        let scale = 1.0 / (1.0 - rate);
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| {
                if self.rng.uniform() < rate {
                    0.0
                } else {
                    scale
                }
            })
            .collect();
        x.mul(&Tensor::from_vec(mask, x.shape(), &self.device)?)
    }

    /// Forward pass on a (batch, 1024) tensor of 0.0 / 1.0; `train` turns on dropout and batch
    /// statistics (and updates the moving statistics).
    pub fn forward(&mut self, x: &Tensor, train: bool) -> Result<Tensor> {
        match self.arch {
            Arch::Mlp => {
                let h = self.linear_binary(0, x)?.relu()?;
                let h = self.dropout(&h, 0.2, train)?;
                let h = self.linear(1, &h)?.relu()?;
                let h = self.norm(0, &h, train)?;
                let h = self.dropout(&h, 0.1, train)?;
                let h = self.linear(2, &h)?.relu()?;
                self.linear(3, &h)
            }
            Arch::Cnn => {
                let b = x.dim(0)?;
                // Conv1D + softsign + Dropout (whole filters) + MaxPool and the Dense after
                // them, per 3-bit pattern (see `pool`): (b, 102, 207).
                let pats = pool::patterns(&x.flatten_all()?.to_vec1::<f32>()?);
                let hot = Tensor::from_vec(
                    pool::one_hot(&pats, b),
                    (b, 8, pool::POSITIONS),
                    &self.device,
                )?;
                let p = Tensor::from_vec(pool::patterns_matrix(), (8, 3), &self.device)?;
                let table = self.linear(0, &p)?;
                let keep = train.then(|| pool::filter_mask(&mut self.rng, b, 0.2));
                let dense = &self.linears[1];
                let h = pool::conv_pool_dense(
                    &table,
                    &hot,
                    dense.kernel.as_tensor(),
                    dense.bias.as_tensor(),
                    keep,
                    0.2,
                )?;
                let h = self.norm(0, &h, train)?;
                let h = self.dropout(&h, 0.1, train)?;
                let h = softsign(&self.linear(2, &h)?)?; // (b, 102, 100)
                let h = self.linear(3, &h)?;
                let h = self.norm(1, &h, train)?;
                let h = self.dropout(&h, 0.2, train)?;
                let h = self.dropout(&h, 0.2, train)?;
                self.linear(4, &h.reshape((b, 10200))?)
            }
        }
    }

    /// A deep copy of every weight and statistic (for keeping the best epoch).
    pub fn snapshot(&self) -> Result<Vec<Tensor>> {
        let mut v = Vec::new();
        for var in self.vars() {
            v.push(var.as_tensor().copy()?);
        }
        for n in &self.norms {
            v.push(n.mean.copy()?);
            v.push(n.variance.copy()?);
        }
        Ok(v)
    }

    /// The dropout generator's state (see [`Net::set_rng_state`]).
    pub fn rng_state(&self) -> u64 {
        self.rng.state()
    }

    /// Resumes the dropout generator from [`Net::rng_state`].
    pub fn set_rng_state(&mut self, state: u64) {
        self.rng = Rng::from_state(state);
    }

    /// Restores a [`Net::snapshot`].
    pub fn restore(&mut self, snap: &[Tensor]) -> Result<()> {
        let vars = self.vars();
        for (var, t) in vars.iter().zip(snap) {
            var.set(t)?;
        }
        for (k, n) in self.norms.iter_mut().enumerate() {
            n.mean = snap[vars.len() + 2 * k].clone();
            n.variance = snap[vars.len() + 2 * k + 1].clone();
        }
        Ok(())
    }

    /// Every tensor under its name in trajguide's safetensors scheme (Keras layouts), with the
    /// `trajguide.layers` description of the architecture.
    pub fn named_tensors(&self) -> Result<(Vec<NamedTensor>, String)> {
        let mut out = Vec::new();
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        for l in &self.linears {
            out.push((
                format!("{}.kernel", l.name),
                l.shape.clone(),
                flat(l.kernel.as_tensor())?,
            ));
            out.push((
                format!("{}.bias", l.name),
                l.bias.dims().to_vec(),
                flat(l.bias.as_tensor())?,
            ));
        }
        for n in &self.norms {
            let len = vec![n.mean.dim(0)?];
            out.push((
                format!("{}.gamma", n.name),
                len.clone(),
                flat(n.gamma.as_tensor())?,
            ));
            out.push((
                format!("{}.beta", n.name),
                len.clone(),
                flat(n.beta.as_tensor())?,
            ));
            out.push((
                format!("{}.moving_mean", n.name),
                len.clone(),
                flat(&n.mean)?,
            ));
            out.push((
                format!("{}.moving_variance", n.name),
                len,
                flat(&n.variance)?,
            ));
        }
        let layers = match self.arch {
            Arch::Mlp => serde_json::json!([
                {"type": "dense", "name": "dense_0", "activation": "relu"},
                {"type": "dropout", "rate": 0.2},
                {"type": "dense", "name": "dense_1", "activation": "relu"},
                {"type": "batchnorm", "name": "bn_0", "epsilon": EPSILON},
                {"type": "dropout", "rate": 0.1},
                {"type": "dense", "name": "dense_2", "activation": "relu"},
                {"type": "dense", "name": "dense_3", "activation": "linear"},
            ]),
            Arch::Cnn => serde_json::json!([
                {"type": "reshape", "shape": [1, 1024]},
                {"type": "conv1d", "name": "conv_0", "activation": "softsign",
                 "data_format": "channels_first"},
                {"type": "dropout", "rate": 0.2},
                {"type": "maxpool", "pool": 3, "axis": 0},
                {"type": "dense", "name": "dense_0", "activation": "linear"},
                {"type": "batchnorm", "name": "bn_0", "epsilon": EPSILON},
                {"type": "dropout", "rate": 0.1},
                {"type": "conv1d", "name": "conv_1", "activation": "softsign",
                 "data_format": "channels_last"},
                {"type": "dense", "name": "dense_1", "activation": "linear"},
                {"type": "batchnorm", "name": "bn_1", "epsilon": EPSILON},
                {"type": "dropout", "rate": 0.2},
                {"type": "dropout", "rate": 0.2},
                {"type": "flatten"},
                {"type": "dense", "name": "dense_2", "activation": "linear"},
            ]),
        };
        Ok((out, layers.to_string()))
    }
}

/// A tensor's name, Keras shape and values.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// `x / (1 + |x|)`.
fn softsign(x: &Tensor) -> Result<Tensor> {
    x.div(&(x.abs()? + 1.0)?)
}

/// Mean squared error over the batch and both outputs (Keras's `mse`).
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    pred.sub(target)?.sqr()?.mean_all()
}

/// Batch of rows as a (rows, inputs) f32 tensor.
pub fn batch_tensor(pixels: &[u8], rows: usize, dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = pixels.iter().map(|&p| f32::from(p)).collect();
    Tensor::from_vec(v, (rows, pixels.len() / rows.max(1)), dev)
}

/// A (rows, 2) tensor as pairs.
pub fn rows_of(pred: &Tensor) -> Result<Vec<[f32; 2]>> {
    let v = pred.to_vec2::<f32>()?;
    Ok(v.into_iter().map(|r| [r[0], r[1]]).collect())
}
