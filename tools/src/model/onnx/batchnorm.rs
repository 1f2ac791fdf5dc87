//! Per-feature affine maps on the activation, and the patterns that make them BatchNorms.
//!
//! A `Mul` then `Add` by per-feature constants is collected as an [`Affine`] and becomes a
//! BatchNorm layer: with Keras's own γ, β, μ, σ² and ε when the constants are the unfolded
//! expression `x · s + b` with `s = γ/√(σ²+ε)` and `b = β − μ·s` (as jax2onnx writes it), else
//! as γ = scale, β = shift, μ = 0, σ² = 1, ε = 0 (exact).

use std::rc::Rc;

use super::super::source::SourceLayer;
use super::value::{Act, BinOp, Expr, Floats, Role, UnOp};

struct Bn {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    mean: Vec<f32>,
    variance: Vec<f32>,
    epsilon: f32,
}

/// `√(σ² + ε)` → (σ², ε).
fn match_sqrt(d: &Floats, n: usize) -> Option<(Vec<f32>, f32)> {
    let Expr::Un(UnOp::Sqrt, t) = &d.expr else {
        return None;
    };
    let Expr::Bin(BinOp::Add, p, q) = &t.expr else {
        return None;
    };
    [(p, q), (q, p)].into_iter().find_map(|(var, eps)| {
        let &[e] = eps.data.as_slice() else {
            return None;
        };
        Some((var.vector(n)?, e))
    })
}

/// `1/√(σ² + ε)` → (σ², ε).
fn match_inv(x: &Floats, n: usize) -> Option<(Vec<f32>, f32)> {
    match &x.expr {
        Expr::Bin(BinOp::Div, one, d)
            if !one.data.is_empty() && one.data.iter().all(|&v| v == 1.0) =>
        {
            match_sqrt(d, n)
        }
        Expr::Un(UnOp::Recip, d) => match_sqrt(d, n),
        _ => None,
    }
}

/// `γ/√(σ² + ε)` → (γ, σ², ε).
fn match_scale(s: &Floats, n: usize) -> Option<(Vec<f32>, Vec<f32>, f32)> {
    match &s.expr {
        Expr::Bin(BinOp::Mul, p, q) => [(p, q), (q, p)].into_iter().find_map(|(inv, g)| {
            let (var, eps) = match_inv(inv, n)?;
            Some((g.vector(n)?, var, eps))
        }),
        Expr::Bin(BinOp::Div, g, d) => {
            let (var, eps) = match_sqrt(d, n)?;
            Some((g.vector(n)?, var, eps))
        }
        _ => match_inv(s, n).map(|(var, eps)| (vec![1.0; n], var, eps)),
    }
}

/// `β − μ·s` (as `β + (−μ)·s`, `β − μ·s` or `(−μ)·s`) → (μ, β).
fn match_shift(b: &Floats, scale: &Floats, n: usize) -> Option<(Vec<f32>, Vec<f32>)> {
    let times_scale = |f: &Floats, negated: bool| -> Option<Vec<f32>> {
        let Expr::Bin(BinOp::Mul, p, q) = &f.expr else {
            return None;
        };
        [(p, q), (q, p)].into_iter().find_map(|(m, s)| {
            if s.data != scale.data {
                return None;
            }
            if negated {
                let Expr::Un(UnOp::Neg, mean) = &m.expr else {
                    return None;
                };
                mean.vector(n)
            } else {
                m.vector(n)
            }
        })
    };
    match &b.expr {
        Expr::Bin(BinOp::Add, p, q) => [(p, q), (q, p)]
            .into_iter()
            .find_map(|(t, beta)| Some((times_scale(t, true)?, beta.vector(n)?))),
        Expr::Bin(BinOp::Sub, beta, t) => Some((times_scale(t, false)?, beta.vector(n)?)),
        _ => times_scale(b, true).map(|m| (m, vec![0.0; n])),
    }
}

fn match_bn(scale: &Floats, shift: &Floats, n: usize) -> Option<Bn> {
    let (gamma, variance, epsilon) = match_scale(scale, n)?;
    let (mean, beta) = match_shift(shift, scale, n)?;
    Some(Bn {
        gamma,
        beta,
        mean,
        variance,
        epsilon,
    })
}

/// A per-feature affine map being collected from `Mul`/`Add` nodes.
pub(super) struct Affine {
    pub(super) name: String,
    pub(super) scale: Vec<f32>,
    pub(super) shift: Vec<f32>,
    pub(super) scale_src: Option<Rc<Floats>>,
    pub(super) shift_src: Option<Rc<Floats>>,
    /// Still exactly one `Mul` followed by at most one `Add`.
    pub(super) plain: bool,
}

impl Affine {
    /// The BatchNorm layer the map is.
    pub(super) fn into_layer(self) -> SourceLayer {
        let n = self.scale.len();
        if self.plain
            && let (Some(s), Some(b)) = (&self.scale_src, &self.shift_src)
            && let Some(bn) = match_bn(s, b, n)
        {
            return SourceLayer::BatchNorm {
                name: self.name,
                gamma: bn.gamma,
                beta: bn.beta,
                mean: bn.mean,
                variance: bn.variance,
                epsilon: bn.epsilon,
            };
        }
        SourceLayer::BatchNorm {
            name: self.name,
            gamma: self.scale,
            beta: self.shift,
            mean: vec![0.0; n],
            variance: vec![1.0; n],
            epsilon: 0.0,
        }
    }
}

/// A constant broadcast against the activation as a vector along `feature` (or a scalar), and
/// the activation's roles after broadcasting (leading size-1 axes may be added).
pub(super) fn per_feature(c: &Floats, a: &Act, feature: Role) -> Option<(Vec<f32>, Vec<Role>)> {
    let n = a.size(feature)?;
    let mut roles = a.roles.clone();
    let k = c.dims.len();
    if k > roles.len() {
        let extra = k - roles.len();
        if c.dims[..extra].iter().any(|&d| d != 1) {
            return None;
        }
        roles.splice(0..0, std::iter::repeat_n(Role::One, extra));
    }
    let off = roles.len() - k;
    let mut along = false;
    for (j, &d) in c.dims.iter().enumerate() {
        if d == 1 {
            continue;
        }
        if roles[off + j] == feature && d == n {
            along = true;
        } else {
            return None;
        }
    }
    let v = if along {
        c.data.clone()
    } else {
        vec![*c.data.first()?; n]
    };
    (v.len() == n).then_some((v, roles))
}
