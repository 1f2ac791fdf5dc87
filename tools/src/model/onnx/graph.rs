//! The graph walk: every node in (topological) order, folded when its inputs are constants,
//! else mapped onto source layers with the activation's axis roles tracked through it. The
//! operators' own rules are in [`super::layout`] (what moves the axes) and [`super::layers`]
//! (what computes).

use std::collections::HashMap;
use std::rc::Rc;

use anyhow::{Context, Result, bail};
use trajguide_core::nn::Activation;

use super::super::source::SourceLayer;
use super::batchnorm::{Affine, per_feature};
use super::fold::{fold, shape_val};
use super::layout::{squeezed, transposed, unsqueezed};
use super::value::{Act, Floats, Role, Val, floats_at, ints_at};
use super::wire::NodeProto;

/// The operators whose activation must be their first input.
const ACTIVATION_FIRST: &[&str] = &[
    "Dropout",
    "Transpose",
    "Unsqueeze",
    "Squeeze",
    "Reshape",
    "Flatten",
    "MatMul",
    "Gemm",
    "Conv",
    "MaxPool",
    "BatchNormalization",
];

/// The layer still taking fused operators.
pub(super) enum Open {
    None,
    /// A Dense or Conv1d (`index` into the layers) whose bias and activation may follow;
    /// `feature` is the role of the axis holding its outputs.
    Linear {
        index: usize,
        feature: Role,
        bias: bool,
        act: bool,
    },
    Affine(Affine),
}

/// The graph walk's state: every named value, the layers so far and the one still open.
pub(super) struct Builder {
    pub(super) vals: HashMap<String, Val>,
    pub(super) layers: Vec<SourceLayer>,
    pub(super) open: Open,
    pub(super) seq: usize,
    /// Elements that folding and layer weights may still allocate.
    pub(super) budget: usize,
}

impl Builder {
    /// Takes `elements` from the allocation budget.
    pub(super) fn charge(&mut self, elements: usize) -> Result<()> {
        self.budget = self
            .budget
            .checked_sub(elements)
            .context("the model needs more memory than its file size justifies")?;
        Ok(())
    }

    /// Ends the open layer (an affine map becomes its BatchNorm).
    pub(super) fn close(&mut self) {
        if let Open::Affine(af) = std::mem::replace(&mut self.open, Open::None) {
            self.layers.push(af.into_layer());
        }
    }

    /// Appends a layer (closing the open one).
    pub(super) fn push(&mut self, layer: SourceLayer) -> Result<()> {
        self.charge(layer.keras_parameters())?;
        self.close();
        self.layers.push(layer);
        Ok(())
    }

    /// Appends a Dense or Conv1D that a bias and an activation may still fuse into.
    pub(super) fn push_linear(
        &mut self,
        layer: SourceLayer,
        feature: Role,
        bias: bool,
    ) -> Result<()> {
        self.push(layer)?;
        self.open = Open::Linear {
            index: self.layers.len() - 1,
            feature,
            bias,
            act: false,
        };
        Ok(())
    }

    /// The bias and activation of the Dense or Conv1D at `index`.
    fn linear_mut(&mut self, index: usize) -> Option<(&mut Vec<f32>, &mut Activation)> {
        match self.layers.get_mut(index)? {
            SourceLayer::Dense {
                bias, activation, ..
            }
            | SourceLayer::Conv1d {
                bias, activation, ..
            } => Some((bias, activation)),
            _ => None,
        }
    }

    /// Evaluates node `n`: folds it if all its inputs are constants, else maps it onto the
    /// layers.
    pub(super) fn node(&mut self, n: &NodeProto) -> Result<Val> {
        if !matches!(n.domain(), "" | "ai.onnx") {
            bail!("operator domain `{}` is not supported", n.domain());
        }
        let mut ins = Vec::with_capacity(n.input.len());
        for name in &n.input {
            if name.is_empty() {
                ins.push(None);
                continue;
            }
            match self.vals.get(name) {
                None => bail!(
                    "input `{name}` is not produced by an earlier node, an initializer or the \
                     graph input"
                ),
                Some(Val::Bad(why)) => bail!("input `{name}`: {why}"),
                Some(v) => ins.push(Some(v.clone())),
            }
        }
        let acts: Vec<usize> = ins
            .iter()
            .enumerate()
            .filter(|(_, v)| matches!(v, Some(Val::Act(_))))
            .map(|(i, _)| i)
            .collect();
        match acts[..] {
            [] => {
                let v = fold(n, &ins)?;
                self.charge(match &v {
                    Val::F(f) => f.data.len(),
                    Val::I(i) => i.data.len(),
                    _ => 0,
                })?;
                Ok(v)
            }
            [at] => match &ins[at] {
                Some(Val::Act(a)) => {
                    let a = a.clone();
                    self.on_act(n, &ins, at, a)
                }
                _ => bail!("internal: activation input vanished"),
            },
            _ => bail!(
                "`{}` combines several activations: only sequential graphs are supported",
                n.op_type()
            ),
        }
    }

    /// A node reading the activation (input `at`): the activation it produces.
    fn on_act(&mut self, n: &NodeProto, ins: &[Option<Val>], at: usize, a: Act) -> Result<Val> {
        let op = n.op_type();
        if op == "Shape" {
            return Ok(shape_val(&a.shape(), n));
        }
        if a.seq != self.seq {
            bail!(
                "reads an earlier activation than the latest one: only sequential graphs are \
                 supported"
            );
        }
        if at != 0 && ACTIVATION_FIRST.contains(&op) {
            bail!("the activation must be its first input");
        }
        let mut out = a.clone();
        match op {
            "Identity" => {}
            "Dropout" => self.dropout(n, ins)?,
            "Transpose" => out.roles = transposed(n, &a)?,
            "Unsqueeze" => out.roles = unsqueezed(n, ins, &a)?,
            "Squeeze" => out.roles = squeezed(n, ins, &a)?,
            "Reshape" => {
                let target = ints_at(ins, 1, "the target shape")?;
                let allowzero = n.int("allowzero").unwrap_or(0) != 0;
                self.reshape(&a, &mut out, &target.data, allowzero)?;
            }
            "Flatten" => self.flatten(n, &a, &mut out)?,
            "MatMul" => self.matmul(n, ins, &a, &mut out)?,
            "Gemm" => self.gemm(n, ins, &a, &mut out)?,
            "Conv" => self.conv(n, ins, &a, &mut out)?,
            "MaxPool" => self.max_pool(n, &a, &mut out)?,
            "BatchNormalization" => self.batch_norm(n, ins, &a)?,
            "Relu" | "Softsign" => self.activation(op)?,
            "Add" | "Sub" | "Mul" => {
                if ins.len() != 2 {
                    bail!("expected 2 inputs");
                }
                if op == "Sub" && at != 0 {
                    bail!("subtracting the activation from a constant is not supported");
                }
                let c = floats_at(ins, 1 - at, "the constant operand")?;
                out.roles = self.affine(op, &c, &a, n.layer_name())?;
            }
            other => bail!("operator `{other}` is not supported on the activation"),
        }
        self.seq += 1;
        out.seq = self.seq;
        Ok(Val::Act(out))
    }

    /// `Relu` or `Softsign`: the activation of the Dense or Conv1D just before.
    fn activation(&mut self, op: &str) -> Result<()> {
        let f = if op == "Relu" {
            Activation::Relu
        } else {
            Activation::Softsign
        };
        match self.open {
            Open::Linear {
                index, ref mut act, ..
            } if !*act => {
                *act = true;
                if let Some((_, activation)) = self.linear_mut(index) {
                    *activation = f;
                }
                Ok(())
            }
            _ => bail!(
                "`{op}` must directly follow a MatMul, Gemm or Conv (and its bias Add): an \
                 activation elsewhere is not supported"
            ),
        }
    }

    /// `Add`/`Sub`/`Mul` of the activation by a constant; returns the output roles.
    fn affine(&mut self, op: &str, c: &Rc<Floats>, a: &Act, name: String) -> Result<Vec<Role>> {
        if op != "Mul"
            && let Open::Linear {
                index,
                feature,
                bias: false,
                act: false,
            } = self.open
            && let Some((v, roles)) = per_feature(c, a, feature)
        {
            if let Some((bias, _)) = self.linear_mut(index) {
                *bias = if op == "Sub" {
                    v.iter().map(|x| -x).collect()
                } else {
                    v
                };
            }
            self.open = Open::Linear {
                index,
                feature,
                bias: true,
                act: false,
            };
            return Ok(roles);
        }
        let (mut v, roles) = per_feature(c, a, Role::Col).with_context(|| {
            format!(
                "the constant of shape {:?} is not a per-feature vector of the last axis of the \
                 activation {}",
                c.dims,
                a.describe()
            )
        })?;
        if op == "Sub" {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        let src = (op != "Sub").then(|| c.clone());
        if let Open::Affine(af) = &mut self.open {
            if op == "Mul" {
                for ((s, b), x) in af.scale.iter_mut().zip(af.shift.iter_mut()).zip(&v) {
                    *s *= x;
                    *b *= x;
                }
                af.plain = false;
            } else {
                for (b, x) in af.shift.iter_mut().zip(&v) {
                    *b += x;
                }
                if af.plain && af.shift_src.is_none() && src.is_some() {
                    af.shift_src = src;
                } else {
                    af.plain = false;
                }
            }
            return Ok(roles);
        }
        self.close();
        let n = v.len();
        self.open = Open::Affine(if op == "Mul" {
            Affine {
                name,
                scale: v,
                shift: vec![0.0; n],
                scale_src: src,
                shift_src: None,
                plain: true,
            }
        } else {
            Affine {
                name,
                scale: vec![1.0; n],
                shift: v,
                scale_src: None,
                shift_src: None,
                plain: false,
            }
        });
        Ok(roles)
    }
}
