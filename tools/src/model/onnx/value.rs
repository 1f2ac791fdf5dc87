//! The values of the abstract interpreter: the activation, with the Keras role of each of its
//! axes, and the float and integer constants (with how each float constant was computed, for
//! recognising unfolded BatchNorms), decoded from the file's tensors.

use std::rc::Rc;

use anyhow::{Context, Result, anyhow, bail};

use super::wire::{DataType, NodeProto, TensorProto};
use super::{MAX_EXPR_DEPTH, MAX_RANK};

/// What an axis of the activation holds, in Keras terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Role {
    /// The batch.
    Batch,
    /// The rows of a (rows, cols) activation (absent for a vector).
    Row,
    /// The columns, or the features of a vector: what Dense and BatchNorm act on.
    Col,
    /// An inserted axis of size 1.
    One,
}

/// The activation.
#[derive(Clone, Debug)]
pub(super) struct Act {
    /// Which operator produced it (to refuse branches).
    pub(super) seq: usize,
    /// Role of each ONNX axis.
    pub(super) roles: Vec<Role>,
    /// Keras rows (1 for a vector).
    pub(super) rows: usize,
    /// Keras columns / features.
    pub(super) cols: usize,
}

impl Act {
    pub(super) fn size(&self, r: Role) -> Option<usize> {
        match r {
            Role::Row => Some(self.rows),
            Role::Col => Some(self.cols),
            Role::One => Some(1),
            Role::Batch => None,
        }
    }

    pub(super) fn is_matrix(&self) -> bool {
        self.roles.contains(&Role::Row)
    }

    /// Laid out like the Keras tensor (batch, [rows,] cols), up to size-1 axes.
    pub(super) fn canonical(&self) -> bool {
        let core: Vec<Role> = self
            .roles
            .iter()
            .copied()
            .filter(|&r| r != Role::One)
            .collect();
        core == [Role::Batch, Role::Col] || core == [Role::Batch, Role::Row, Role::Col]
    }

    pub(super) fn shape(&self) -> Vec<IDim> {
        self.roles
            .iter()
            .map(|&r| match self.size(r) {
                Some(n) => IDim::N(n as i64),
                None => IDim::Batch,
            })
            .collect()
    }

    pub(super) fn describe(&self) -> String {
        let d: Vec<String> = self
            .shape()
            .iter()
            .map(|d| match d {
                IDim::N(n) => n.to_string(),
                IDim::Batch => "batch".into(),
            })
            .collect();
        format!("({})", d.join(", "))
    }
}

/// An integer element: a number or the (symbolic) batch size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum IDim {
    N(i64),
    Batch,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum UnOp {
    Neg,
    Sqrt,
    Recip,
}

/// How a float constant was computed (for recognising unfolded BatchNorms).
#[derive(Clone)]
pub(super) enum Expr {
    Leaf,
    Bin(BinOp, Rc<Floats>, Rc<Floats>),
    Un(UnOp, Rc<Floats>),
}

/// A float constant; `data.len()` is the product of `dims`.
pub(super) struct Floats {
    pub(super) dims: Vec<usize>,
    pub(super) data: Vec<f32>,
    pub(super) expr: Expr,
    pub(super) depth: u8,
}

impl Floats {
    pub(super) fn leaf(dims: Vec<usize>, data: Vec<f32>) -> Rc<Floats> {
        Rc::new(Floats {
            dims,
            data,
            expr: Expr::Leaf,
            depth: 0,
        })
    }

    pub(super) fn computed(dims: Vec<usize>, data: Vec<f32>, expr: Expr) -> Rc<Floats> {
        let depth = match &expr {
            Expr::Leaf => 0,
            Expr::Bin(_, a, b) => a.depth.max(b.depth) + 1,
            Expr::Un(_, a) => a.depth + 1,
        };
        if depth > MAX_EXPR_DEPTH {
            return Floats::leaf(dims, data);
        }
        Rc::new(Floats {
            dims,
            data,
            expr,
            depth,
        })
    }

    /// The same values under other dims (data order unchanged).
    pub(super) fn redimensioned(&self, dims: Vec<usize>) -> Rc<Floats> {
        Rc::new(Floats {
            dims,
            data: self.data.clone(),
            expr: self.expr.clone(),
            depth: self.depth,
        })
    }

    /// The values as a vector of `n`, when at most one axis is longer than 1.
    pub(super) fn vector(&self, n: usize) -> Option<Vec<f32>> {
        (self.data.len() == n && self.dims.iter().filter(|&&d| d != 1).count() <= 1)
            .then(|| self.data.clone())
    }
}

/// An integer constant (shapes, axes, indices).
pub(super) struct Ints {
    pub(super) dims: Vec<usize>,
    pub(super) data: Vec<IDim>,
}

#[derive(Clone)]
pub(super) enum Val {
    Act(Act),
    F(Rc<Floats>),
    I(Rc<Ints>),
    /// A tensor that cannot be used, and why.
    Bad(Rc<str>),
}

pub(super) fn count(dims: &[usize]) -> Option<usize> {
    dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
}

/// Decodes an initializer or a `Constant`'s tensor.
pub(super) fn tensor_val(t: &TensorProto) -> Result<Val> {
    let name = t.name();
    if t.is_external() {
        bail!("tensor `{name}` keeps its data outside the file (external or segmented data)");
    }
    let dims = t
        .dims
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| anyhow!("tensor `{name}` has dimension {d}")))
        .collect::<Result<Vec<usize>>>()?;
    if dims.len() > MAX_RANK {
        bail!("tensor `{name}` has rank {}", dims.len());
    }
    let n = count(&dims).with_context(|| format!("tensor `{name}` is too large"))?;
    // raw_data when present (and not an empty stand-in for the typed field).
    let raw = |width: usize, typed: usize| -> Result<Option<&[u8]>> {
        match t.raw_data.as_deref() {
            Some(r) if !r.is_empty() || typed == 0 => {
                if Some(r.len()) != n.checked_mul(width) {
                    bail!(
                        "tensor `{name}`: raw_data has {} bytes, expected {n} values of {width}",
                        r.len()
                    );
                }
                Ok(Some(r))
            }
            _ => {
                if typed != n {
                    bail!("tensor `{name}`: {typed} values stored, the shape needs {n}");
                }
                Ok(None)
            }
        }
    };
    let ints = |v: Vec<i64>| {
        Val::I(Rc::new(Ints {
            dims: dims.clone(),
            data: v.into_iter().map(IDim::N).collect(),
        }))
    };
    let data_type = t.data_type();
    Ok(match DataType::try_from(data_type) {
        Ok(DataType::Float) => {
            let data = match raw(4, t.float_data.len())? {
                Some(r) => r
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                None => t.float_data.clone(),
            };
            Val::F(Floats::leaf(dims.clone(), data))
        }
        Ok(DataType::Double) => {
            let data = match raw(8, t.double_data.len())? {
                Some(r) => r
                    .chunks_exact(8)
                    .map(|c| {
                        f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
                    })
                    .collect(),
                None => t.double_data.iter().map(|&v| v as f32).collect(),
            };
            Val::F(Floats::leaf(dims.clone(), data))
        }
        Ok(DataType::Int64) => ints(match raw(8, t.int64_data.len())? {
            Some(r) => r
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            None => t.int64_data.clone(),
        }),
        Ok(DataType::Int32) => ints(match raw(4, t.int32_data.len())? {
            Some(r) => r
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            None => t.int32_data.iter().map(|&v| i64::from(v)).collect(),
        }),
        Ok(DataType::Bool) => ints(match raw(1, t.int32_data.len())? {
            Some(r) => r.iter().map(|&b| i64::from(b != 0)).collect(),
            None => t.int32_data.iter().map(|&v| i64::from(v != 0)).collect(),
        }),
        _ => bail!(
            "tensor `{name}` has ONNX data type {data_type}; only FLOAT, DOUBLE, INT32, INT64 and BOOL \
             are supported"
        ),
    })
}

// Operands of a node, by input position.

pub(super) fn plain_ints(v: &Ints, what: &str) -> Result<Vec<i64>> {
    v.data
        .iter()
        .map(|d| match d {
            IDim::N(x) => Ok(*x),
            IDim::Batch => bail!("{what} depends on the batch size"),
        })
        .collect()
}

pub(super) fn input<'v>(ins: &'v [Option<Val>], i: usize, what: &str) -> Result<&'v Val> {
    ins.get(i)
        .and_then(Option::as_ref)
        .with_context(|| format!("{what} (input {i}) is missing"))
}

pub(super) fn floats_at(ins: &[Option<Val>], i: usize, what: &str) -> Result<Rc<Floats>> {
    match input(ins, i, what)? {
        Val::F(f) => Ok(f.clone()),
        Val::I(_) => bail!("{what} (input {i}) is an integer tensor, expected floats"),
        _ => bail!("{what} (input {i}) must be a constant"),
    }
}

pub(super) fn opt_floats_at(
    ins: &[Option<Val>],
    i: usize,
    what: &str,
) -> Result<Option<Rc<Floats>>> {
    match ins.get(i) {
        None | Some(None) => Ok(None),
        Some(Some(_)) => floats_at(ins, i, what).map(Some),
    }
}

pub(super) fn ints_at(ins: &[Option<Val>], i: usize, what: &str) -> Result<Rc<Ints>> {
    match input(ins, i, what)? {
        Val::I(v) => Ok(v.clone()),
        Val::F(_) => bail!("{what} (input {i}) is a float tensor, expected integers"),
        _ => bail!("{what} (input {i}) must be a constant"),
    }
}

/// `axes` from the attribute (older opsets) or the input `i` (opset 13+).
pub(super) fn axes_of(n: &NodeProto, ins: &[Option<Val>], i: usize) -> Result<Option<Vec<i64>>> {
    if let Some(a) = n.ints("axes") {
        return Ok(Some(a.to_vec()));
    }
    match ins.get(i) {
        Some(Some(_)) => Ok(Some(plain_ints(&*ints_at(ins, i, "axes")?, "axes")?)),
        _ => Ok(None),
    }
}
