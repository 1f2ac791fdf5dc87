//! Constant folding: evaluating a node all of whose inputs are constants (initializers,
//! `Constant` nodes, the activation's shape), including the shape arithmetic
//! `Shape → Gather → Unsqueeze → Concat → Reshape` that exporters emit for the batch axis.

use std::rc::Rc;

use anyhow::{Context, Result, bail};

use super::shape::{
    axis, broadcast, concat, insert_at, permutation, reshape_dims, shape_range, transpose,
    unsqueeze_positions,
};
use super::value::{
    BinOp, Expr, Floats, IDim, Ints, UnOp, Val, axes_of, count, input, ints_at, plain_ints,
    tensor_val,
};
use super::wire::NodeProto;

fn map_dims(v: &Val, f: impl FnOnce(&[usize]) -> Result<Vec<usize>>) -> Result<Val> {
    Ok(match v {
        Val::F(x) => Val::F(x.redimensioned(f(&x.dims)?)),
        Val::I(x) => Val::I(Rc::new(Ints {
            dims: f(&x.dims)?,
            data: x.data.clone(),
        })),
        _ => bail!("expected a constant"),
    })
}

fn scalar_or_vec_f(data: Vec<f32>, scalar: bool) -> Val {
    let dims = if scalar { vec![] } else { vec![data.len()] };
    Val::F(Floats::leaf(dims, data))
}

fn scalar_or_vec_i(data: Vec<i64>, scalar: bool) -> Val {
    let dims = if scalar { vec![] } else { vec![data.len()] };
    Val::I(Rc::new(Ints {
        dims,
        data: data.into_iter().map(IDim::N).collect(),
    }))
}

pub(super) fn shape_val(shape: &[IDim], n: &NodeProto) -> Val {
    let (s, e) = shape_range(shape.len(), n.int("start"), n.int("end"));
    let data = shape[s..e].to_vec();
    Val::I(Rc::new(Ints {
        dims: vec![data.len()],
        data,
    }))
}

fn int_op(op: BinOp, x: IDim, y: IDim) -> Result<IDim> {
    let (IDim::N(a), IDim::N(b)) = (x, y) else {
        bail!("arithmetic on the batch size is not supported")
    };
    let r = match op {
        BinOp::Add => a.checked_add(b),
        BinOp::Sub => a.checked_sub(b),
        BinOp::Mul => a.checked_mul(b),
        BinOp::Div => a.checked_div(b),
    };
    r.map(IDim::N)
        .context("integer overflow or division by zero")
}

/// Evaluates a node all of whose inputs are constants.
pub(super) fn fold(n: &NodeProto, ins: &[Option<Val>]) -> Result<Val> {
    let op = n.op_type();
    let x = || input(ins, 0, "the data");
    match op {
        "Constant" => constant(n),
        "Identity" => Ok(x()?.clone()),
        "Reshape" => {
            let target = ints_at(ins, 1, "the target shape")?;
            let allowzero = n.int("allowzero").unwrap_or(0) != 0;
            map_dims(x()?, |d| reshape_dims(d, &target.data, allowzero))
        }
        "Flatten" => flatten(n, x()?),
        "Unsqueeze" => {
            let axes = axes_of(n, ins, 1)?.context("`axes` is missing")?;
            map_dims(x()?, |d| {
                Ok(insert_at(d, &unsqueeze_positions(&axes, d.len())?, 1))
            })
        }
        "Squeeze" => squeeze(axes_of(n, ins, 1)?, x()?),
        "Transpose" => transposed(n, x()?),
        "Shape" => shape_of(n, x()?),
        "Gather" => gather(n, ins),
        "Concat" => concatenated(n, ins),
        "Cast" => cast(n, x()?),
        "Add" | "Sub" | "Mul" | "Div" => binary(op, ins),
        "Neg" | "Sqrt" | "Reciprocal" => unary(op, x()?),
        _ => bail!("operator `{op}` is not supported (on constants)"),
    }
}

/// `Constant`: its `value` tensor (kept as a [`Val::Bad`] if it cannot be decoded, so that
/// only a use of it is an error) or one of the `value_float(s)` / `value_int(s)` attributes.
fn constant(n: &NodeProto) -> Result<Val> {
    if let Some(a) = n.attr("value") {
        let t = a.t.as_ref().context("`value` is not a tensor")?;
        return Ok(tensor_val(t).unwrap_or_else(|e| Val::Bad(format!("{e:#}").into())));
    }
    if let Some(f) = n.float("value_float") {
        return Ok(scalar_or_vec_f(vec![f], true));
    }
    if let Some(a) = n.attr("value_floats") {
        return Ok(scalar_or_vec_f(a.floats.clone(), false));
    }
    if let Some(i) = n.int("value_int") {
        return Ok(scalar_or_vec_i(vec![i], true));
    }
    if let Some(a) = n.attr("value_ints") {
        return Ok(scalar_or_vec_i(a.ints.clone(), false));
    }
    bail!("only `value`, `value_float(s)` and `value_int(s)` constants are supported")
}

/// `Flatten` at `axis` (default 1): a matrix of the dimensions before and from it.
fn flatten(n: &NodeProto, x: &Val) -> Result<Val> {
    let ax = n.int("axis").unwrap_or(1);
    map_dims(x, |d| {
        let a = if ax == d.len() as i64 {
            d.len()
        } else {
            axis(ax, d.len())?
        };
        Ok(vec![
            count(&d[..a]).context("too large")?,
            count(&d[a..]).context("too large")?,
        ])
    })
}

/// `Squeeze` of `axes` (every size-1 axis without them).
fn squeeze(axes: Option<Vec<i64>>, x: &Val) -> Result<Val> {
    map_dims(x, |d| match axes {
        None => Ok(d.iter().copied().filter(|&v| v != 1).collect()),
        Some(axes) => {
            let drop = axes
                .iter()
                .map(|&a| axis(a, d.len()))
                .collect::<Result<Vec<_>>>()?;
            if drop.iter().any(|&a| d[a] != 1) {
                bail!("cannot squeeze axes {axes:?} of shape {d:?}");
            }
            Ok(d.iter()
                .enumerate()
                .filter(|(i, _)| !drop.contains(i))
                .map(|(_, &v)| v)
                .collect())
        }
    })
}

/// `Transpose`. A float vector (at most one axis longer than 1) keeps its expression: its values
/// do not move, so an unfolded BatchNorm's constants are still recognised.
fn transposed(n: &NodeProto, x: &Val) -> Result<Val> {
    match x {
        Val::F(f) => {
            let perm = permutation(n.ints("perm"), f.dims.len())?;
            let (dims, data) = transpose(&f.dims, &f.data, &perm)?;
            Ok(Val::F(if f.dims.iter().filter(|&&d| d != 1).count() <= 1 {
                f.redimensioned(dims)
            } else {
                Floats::leaf(dims, data)
            }))
        }
        Val::I(v) => {
            let perm = permutation(n.ints("perm"), v.dims.len())?;
            let (dims, data) = transpose(&v.dims, &v.data, &perm)?;
            Ok(Val::I(Rc::new(Ints { dims, data })))
        }
        _ => bail!("expected a constant"),
    }
}

/// `Shape` of a constant.
fn shape_of(n: &NodeProto, x: &Val) -> Result<Val> {
    let dims = match x {
        Val::F(f) => &f.dims,
        Val::I(v) => &v.dims,
        _ => bail!("expected a constant"),
    };
    let shape = dims
        .iter()
        .map(|&d| Ok(IDim::N(i64::try_from(d)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok(shape_val(&shape, n))
}

/// `Gather` from a 1-D constant.
fn gather(n: &NodeProto, ins: &[Option<Val>]) -> Result<Val> {
    let idx = ints_at(ins, 1, "the indices")?;
    let positions = plain_ints(&idx, "the indices")?;
    let gather = |dims: &[usize]| -> Result<Vec<usize>> {
        if dims.len() != 1 || axis(n.int("axis").unwrap_or(0), 1)? != 0 {
            bail!("only gathering from a 1-D constant is supported");
        }
        positions.iter().map(|&p| axis(p, dims[0])).collect()
    };
    match input(ins, 0, "the data")? {
        Val::I(v) => {
            let data = gather(&v.dims)?.iter().map(|&p| v.data[p]).collect();
            Ok(Val::I(Rc::new(Ints {
                dims: idx.dims.clone(),
                data,
            })))
        }
        Val::F(f) => {
            let data = gather(&f.dims)?.iter().map(|&p| f.data[p]).collect();
            Ok(Val::F(Floats::leaf(idx.dims.clone(), data)))
        }
        _ => bail!("expected a constant"),
    }
}

/// `Concat` of constants, all integer or all float.
fn concatenated(n: &NodeProto, ins: &[Option<Val>]) -> Result<Val> {
    let ax = n.int("axis").context("`axis` is missing")?;
    let vals: Vec<&Val> = ins.iter().flatten().collect();
    if vals.iter().all(|v| matches!(v, Val::I(_))) {
        let parts: Vec<(&[usize], &[IDim])> = vals
            .iter()
            .filter_map(|v| match v {
                Val::I(x) => Some((x.dims.as_slice(), x.data.as_slice())),
                _ => None,
            })
            .collect();
        let (dims, data) = concat(&parts, ax)?;
        Ok(Val::I(Rc::new(Ints { dims, data })))
    } else if vals.iter().all(|v| matches!(v, Val::F(_))) {
        let parts: Vec<(&[usize], &[f32])> = vals
            .iter()
            .filter_map(|v| match v {
                Val::F(x) => Some((x.dims.as_slice(), x.data.as_slice())),
                _ => None,
            })
            .collect();
        let (dims, data) = concat(&parts, ax)?;
        Ok(Val::F(Floats::leaf(dims, data)))
    } else {
        bail!("cannot concatenate float and integer tensors")
    }
}

/// `Cast` between the float (FLOAT, DOUBLE) and integer (INT32, INT64) types.
fn cast(n: &NodeProto, x: &Val) -> Result<Val> {
    let to = n.int("to").context("`to` is missing")?;
    match (x, to) {
        (Val::F(_), 1 | 11) | (Val::I(_), 6 | 7) => Ok(x.clone()),
        (Val::I(v), 1 | 11) => {
            let data = plain_ints(v, "a cast to float")?
                .iter()
                .map(|&i| i as f32)
                .collect();
            Ok(Val::F(Floats::leaf(v.dims.clone(), data)))
        }
        (Val::F(f), 6 | 7) => Ok(Val::I(Rc::new(Ints {
            dims: f.dims.clone(),
            data: f.data.iter().map(|&v| IDim::N(v as i64)).collect(),
        }))),
        _ => bail!("cast to ONNX data type {to} is not supported"),
    }
}

/// `Add`, `Sub`, `Mul` or `Div` of two constants of the same kind, broadcast.
fn binary(op: &str, ins: &[Option<Val>]) -> Result<Val> {
    let bop = match op {
        "Add" => BinOp::Add,
        "Sub" => BinOp::Sub,
        "Mul" => BinOp::Mul,
        _ => BinOp::Div,
    };
    match (input(ins, 0, "A")?, input(ins, 1, "B")?) {
        (Val::F(a), Val::F(b)) => {
            let (dims, data) =
                broadcast((&a.dims, &a.data), (&b.dims, &b.data), |x: f32, y: f32| {
                    Ok(match bop {
                        BinOp::Add => x + y,
                        BinOp::Sub => x - y,
                        BinOp::Mul => x * y,
                        BinOp::Div => x / y,
                    })
                })?;
            Ok(Val::F(Floats::computed(
                dims,
                data,
                Expr::Bin(bop, a.clone(), b.clone()),
            )))
        }
        (Val::I(a), Val::I(b)) => {
            let (dims, data) = broadcast((&a.dims, &a.data), (&b.dims, &b.data), |x, y| {
                int_op(bop, x, y)
            })?;
            Ok(Val::I(Rc::new(Ints { dims, data })))
        }
        _ => bail!("mixed float and integer operands are not supported"),
    }
}

/// `Neg`, `Sqrt` or `Reciprocal` of a float constant (`Neg` of an integer one too).
fn unary(op: &str, x: &Val) -> Result<Val> {
    match x {
        Val::F(f) => {
            let (uop, g): (UnOp, fn(f32) -> f32) = match op {
                "Neg" => (UnOp::Neg, |v| -v),
                "Sqrt" => (UnOp::Sqrt, f32::sqrt),
                _ => (UnOp::Recip, |v| 1.0 / v),
            };
            let data = f.data.iter().map(|&v| g(v)).collect();
            Ok(Val::F(Floats::computed(
                f.dims.clone(),
                data,
                Expr::Un(uop, f.clone()),
            )))
        }
        Val::I(v) if op == "Neg" => Ok(Val::I(Rc::new(Ints {
            dims: v.dims.clone(),
            data: v
                .data
                .iter()
                .map(|&d| int_op(BinOp::Sub, IDim::N(0), d))
                .collect::<Result<_>>()?,
        }))),
        _ => bail!("`{op}` of an integer tensor is not supported"),
    }
}
