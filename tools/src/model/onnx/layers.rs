//! Operators that compute on the activation and become source layers: `Dropout`, `MatMul`,
//! `Gemm`, `Conv`, `MaxPool` and `BatchNormalization`.

use anyhow::{Context, Result, bail};
use trajguide_core::nn::Activation;

use super::super::source::SourceLayer;
use super::batchnorm::per_feature;
use super::graph::Builder;
use super::shape::transpose;
use super::value::{Act, IDim, Role, Val, floats_at, opt_floats_at};
use super::wire::NodeProto;

impl Builder {
    /// `Dropout` (inference mode only) → Dropout.
    pub(super) fn dropout(&mut self, n: &NodeProto, ins: &[Option<Val>]) -> Result<()> {
        if let Some(Some(v)) = ins.get(2) {
            let training = match v {
                Val::I(t) => t.data.iter().any(|&d| d != IDim::N(0)),
                Val::F(t) => t.data.iter().any(|&d| d != 0.0),
                _ => true,
            };
            if training {
                bail!("training mode is not supported");
            }
        }
        let rate = match ins.get(1) {
            Some(Some(_)) => {
                let r = floats_at(ins, 1, "the ratio")?;
                *r.data.first().context("empty ratio")?
            }
            _ => n.float("ratio").unwrap_or(0.5),
        };
        self.push(SourceLayer::Dropout { rate })
    }

    /// `MatMul` by an `[in, out]` constant on the features → Dense.
    pub(super) fn matmul(
        &mut self,
        n: &NodeProto,
        ins: &[Option<Val>],
        a: &Act,
        out: &mut Act,
    ) -> Result<()> {
        let shape = a.describe();
        let w = floats_at(ins, 1, "the weight")?;
        let &[ni, no] = w.dims.as_slice() else {
            bail!("weight of shape {:?} is not a matrix [in, out]", w.dims)
        };
        if a.roles.last() != Some(&Role::Col) {
            bail!(
                "multiplies the activation {shape} over an axis other than its features \
                 (transposed)"
            );
        }
        if ni != a.cols || ni == 0 || no == 0 {
            bail!("weight [{ni}, {no}] does not fit the activation {shape}");
        }
        out.cols = no;
        self.push_linear(
            SourceLayer::Dense {
                name: n.layer_name(),
                inputs: ni,
                outputs: no,
                kernel: w.data.clone(),
                bias: vec![0.0; no],
                activation: Activation::Linear,
            },
            Role::Col,
            false,
        )
    }

    /// `Gemm` (with `transB`, `alpha`, `beta` and `C`) on (batch, features) → Dense.
    pub(super) fn gemm(
        &mut self,
        n: &NodeProto,
        ins: &[Option<Val>],
        a: &Act,
        out: &mut Act,
    ) -> Result<()> {
        let shape = a.describe();
        if a.roles != [Role::Batch, Role::Col] {
            bail!("Gemm on the activation {shape}: only (batch, features) is supported");
        }
        if n.int("transA").unwrap_or(0) != 0 {
            bail!("transA is not supported");
        }
        let b = floats_at(ins, 1, "B")?;
        let &[d0, d1] = b.dims.as_slice() else {
            bail!("B of shape {:?} is not a matrix", b.dims)
        };
        let trans_b = n.int("transB").unwrap_or(0) != 0;
        let (ni, no) = if trans_b { (d1, d0) } else { (d0, d1) };
        if ni != a.cols || ni == 0 || no == 0 {
            bail!(
                "B of shape {:?} (transB = {}) does not fit the activation {shape}",
                b.dims,
                u8::from(trans_b)
            );
        }
        let mut kernel = if trans_b {
            transpose(&b.dims, &b.data, &[1, 0])?.1
        } else {
            b.data.clone()
        };
        let alpha = n.float("alpha").unwrap_or(1.0);
        if alpha != 1.0 {
            kernel.iter_mut().for_each(|k| *k *= alpha);
        }
        out.cols = no;
        let (bias, has_bias) = match opt_floats_at(ins, 2, "C")? {
            Some(c) => {
                let beta = n.float("beta").unwrap_or(1.0);
                let (v, _) = per_feature(&c, out, Role::Col)
                    .filter(|(_, r)| r.len() == 2)
                    .with_context(|| {
                        format!("C of shape {:?} is not a bias of {no} outputs", c.dims)
                    })?;
                (v.iter().map(|x| x * beta).collect(), true)
            }
            None => (vec![0.0; no], false),
        };
        self.push_linear(
            SourceLayer::Dense {
                name: n.layer_name(),
                inputs: ni,
                outputs: no,
                kernel,
                bias,
                activation: Activation::Linear,
            },
            Role::Col,
            has_bias,
        )
    }

    /// `BatchNormalization` (inference mode) on the last Keras axis → BatchNorm.
    pub(super) fn batch_norm(&mut self, n: &NodeProto, ins: &[Option<Val>], a: &Act) -> Result<()> {
        let shape = a.describe();
        if a.roles.get(1) != Some(&Role::Col) {
            bail!(
                "normalises axis 1 of {shape}, which is not the last axis of the Keras activation"
            );
        }
        if n.int("training_mode").unwrap_or(0) != 0 {
            bail!("training mode is not supported");
        }
        let c = a.cols;
        let get = |i: usize, what: &str| -> Result<Vec<f32>> {
            let f = floats_at(ins, i, what)?;
            f.vector(c)
                .with_context(|| format!("{what} has shape {:?}, expected [{c}]", f.dims))
        };
        let layer = SourceLayer::BatchNorm {
            gamma: get(1, "scale")?,
            beta: get(2, "B")?,
            mean: get(3, "input_mean")?,
            variance: get(4, "input_var")?,
            epsilon: n.float("epsilon").unwrap_or(1e-5),
            name: n.layer_name(),
        };
        self.push(layer)
    }

    /// `Conv` → Conv1D: `channels_first` when the channel axis holds the Keras rows.
    pub(super) fn conv(
        &mut self,
        n: &NodeProto,
        ins: &[Option<Val>],
        a: &Act,
        out: &mut Act,
    ) -> Result<()> {
        let name = n.layer_name();
        let shape = a.describe();
        let r = a.roles.len();
        let w = floats_at(ins, 1, "the weight")?;
        if r < 3 || w.dims.len() != r {
            bail!(
                "weight of shape {:?} on the activation {shape}: only 1-D convolutions are \
                 supported",
                w.dims
            );
        }
        if matches!(a.roles[0], Role::Row | Role::Col) {
            bail!("the activation {shape} has features on the batch axis of the convolution");
        }
        let chan_role = a.roles[1];
        let steps_role = match chan_role {
            Role::Row => Role::Col,
            Role::Col => Role::Row,
            _ => bail!("the activation {shape} has no features on the channel axis"),
        };
        let steps_axis = a.roles[2..]
            .iter()
            .position(|&x| x == steps_role)
            .context("the activation has no steps axis")?;
        let (channels, steps) = if chan_role == Role::Row {
            (a.rows, a.cols)
        } else {
            (a.cols, a.rows)
        };
        let filters = w.dims[0];
        let size = w.dims[2 + steps_axis];
        if w.dims[1] != channels || filters == 0 || size == 0 {
            bail!(
                "weight of shape {:?} does not fit the activation {shape} ({channels} channels)",
                w.dims
            );
        }
        if w.dims[2..]
            .iter()
            .enumerate()
            .any(|(i, &d)| i != steps_axis && d != 1)
        {
            bail!(
                "weight of shape {:?}: only 1-D convolutions are supported",
                w.dims
            );
        }
        if let Some(k) = n.ints("kernel_shape")
            && !k
                .iter()
                .zip(&w.dims[2..])
                .all(|(&x, &y)| usize::try_from(x) == Ok(y))
        {
            bail!("kernel_shape {k:?} does not match the weight {:?}", w.dims);
        }
        let all = |attr: &str, v: i64| n.ints(attr).is_none_or(|s| s.iter().all(|&x| x == v));
        if !all("strides", 1) {
            bail!("only stride 1 is supported");
        }
        if !all("dilations", 1) {
            bail!("only dilation 1 is supported");
        }
        if !all("pads", 0) {
            bail!("only valid padding is supported");
        }
        match n.string("auto_pad").as_deref().unwrap_or("NOTSET") {
            "NOTSET" | "VALID" | "" => {}
            p if p.starts_with("SAME") && size == 1 => {}
            p => bail!("auto_pad {p} is not supported"),
        }
        if n.int("group").unwrap_or(1) != 1 {
            bail!("grouped convolutions are not supported");
        }
        if steps < size {
            bail!("kernel {size} is longer than the {steps} steps of {shape}");
        }
        let out_steps = steps - size + 1;
        // ONNX [filters][channels][size] → Keras [size][channels][filters].
        let mut kernel = vec![0f32; w.data.len()];
        for f in 0..filters {
            for c in 0..channels {
                for k in 0..size {
                    let src = (f * channels + c) * size + k;
                    let dst = (k * channels + c) * filters + f;
                    match (w.data.get(src), kernel.get_mut(dst)) {
                        (Some(&v), Some(d)) => *d = v,
                        _ => bail!("inconsistent weight"),
                    }
                }
            }
        }
        let bias = opt_floats_at(ins, 2, "the bias")?
            .map(|b| {
                b.vector(filters)
                    .with_context(|| format!("bias of shape {:?}, expected [{filters}]", b.dims))
            })
            .transpose()?;
        let has_bias = bias.is_some();
        let channels_first = chan_role == Role::Row;
        if channels_first {
            (out.rows, out.cols) = (filters, out_steps);
        } else {
            (out.rows, out.cols) = (out_steps, filters);
        }
        self.push_linear(
            SourceLayer::Conv1d {
                name,
                size,
                channels,
                filters,
                kernel,
                bias: bias.unwrap_or_else(|| vec![0.0; filters]),
                activation: Activation::Linear,
                channels_first,
            },
            chan_role,
            has_bias,
        )?;
        Ok(())
    }

    /// `MaxPool` over the Keras rows only → MaxPooling1D.
    pub(super) fn max_pool(&mut self, n: &NodeProto, a: &Act, out: &mut Act) -> Result<()> {
        let shape = a.describe();
        let r = a.roles.len();
        if r < 3 {
            bail!("MaxPool on the activation {shape} needs a spatial axis");
        }
        let spatial = r - 2;
        let ks = n
            .ints("kernel_shape")
            .context("`kernel_shape` is missing")?;
        let strides = n.ints("strides");
        if ks.len() != spatial || strides.is_some_and(|s| s.len() != spatial) {
            bail!("kernel_shape {ks:?} does not fit the activation {shape}");
        }
        let all = |attr: &str, v: i64| n.ints(attr).is_none_or(|s| s.iter().all(|&x| x == v));
        if !all("pads", 0) {
            bail!("only valid padding is supported");
        }
        if !all("dilations", 1) {
            bail!("only dilation 1 is supported");
        }
        match n.string("auto_pad").as_deref().unwrap_or("NOTSET") {
            "NOTSET" | "VALID" | "" => {}
            p => bail!("auto_pad {p} is not supported"),
        }
        let mut pool = 1usize;
        for (i, &k) in ks.iter().enumerate() {
            let s = strides.map_or(1, |s| s[i]);
            let role = a.roles[i + 2];
            if role == Role::Row {
                pool = usize::try_from(k)
                    .ok()
                    .filter(|&p| p > 0)
                    .with_context(|| format!("pool size {k}"))?;
                if s != k {
                    bail!("strides {s} differ from the pool size {k}: not supported");
                }
            } else if k != 1 || (s != 1 && role != Role::One) {
                bail!(
                    "pools over axis {} of {shape}, which is not the Keras rows: only \
                     MaxPooling1D over the steps is supported",
                    i + 2
                );
            }
        }
        if pool == 1 {
            return Ok(());
        }
        if pool > a.rows {
            bail!("cannot pool {pool} of the {} rows", a.rows);
        }
        if n.int("ceil_mode").unwrap_or(0) != 0 && !a.rows.is_multiple_of(pool) {
            bail!("ceil_mode with a partial window is not supported");
        }
        out.rows = a.rows / pool;
        self.push(SourceLayer::MaxPool { pool })?;
        Ok(())
    }
}
