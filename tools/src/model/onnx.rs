//! ONNX model files read into a source model.
//!
//! The file is decoded by a small protobuf wire-format reader of the subset of `onnx.proto` the
//! conversion needs (`ModelProto.graph`; `GraphProto` nodes, initializers, inputs and outputs;
//! `NodeProto`; `AttributeProto`; `TensorProto` with `raw_data` or the typed `*_data` fields;
//! `ValueInfoProto` down to the tensor shape). Everything else in the file is skipped.
//!
//! The graph is then walked in its (topological) node order by an abstract interpreter:
//! values computed only from initializers and `Constant` nodes are folded (including the
//! shape arithmetic `Shape → Gather → Unsqueeze → Concat → Reshape` that exporters emit for
//! the batch axis), and the one activation flowing from the graph input to the graph output is
//! tracked with the role of each of its axes (batch, rows, columns or an inserted size-1 axis),
//! so that transposes, unsqueezes and squeezes around an operator can be seen through. The
//! operators on the activation map onto source layers:
//!
//! - `MatMul` by a `[in, out]` constant (on the last axis) and `Gemm` (with `transB`, `alpha`,
//!   `beta` and `C`) → Dense; a following per-feature `Add` becomes its bias and a following
//!   `Relu`/`Softsign` its activation;
//! - `Conv` (1-D, or N-D with every other spatial axis of size 1; valid, stride 1, dilation 1,
//!   group 1) → Conv1D, `channels_first` when the channel axis holds the Keras rows (ONNX's
//!   native layout), channels-last when a `Transpose` put the Keras columns there; its bias input
//!   or a following `Add`, and an activation, fuse as for Dense;
//! - `MaxPool` whose only pooled axis is the Keras rows, with strides equal to the pool size
//!   (whatever size-1 or batch axes the exporter put around it) → MaxPooling1D;
//! - `BatchNormalization` on the last axis → BatchNorm; a per-feature `Mul` then `Add` by
//!   constants → BatchNorm too: with Keras's own γ, β, μ, σ² and ε when the constants are the
//!   unfolded expression `x · γ/√(σ²+ε) + (β − μ·γ/√(σ²+ε))` (as jax2onnx writes it), else as
//!   γ = scale, β = shift, μ = 0, σ² = 1, ε = 0 (exact);
//! - `Reshape`/`Flatten` that keep the batch axis → Reshape (to rows × cols) or Flatten, and
//!   no layer at all when the Keras shape does not change;
//! - `Dropout` → Dropout; `Identity` → nothing.
//!
//! Anything else — other operators, branching graphs, external tensor data, pooling or
//! normalising over another axis — is an error naming the node. No input makes the reader
//! panic: every length, index and size read from the file is checked.

use std::collections::{HashMap, HashSet};
use std::rc::Rc;

use anyhow::{Context, Result, anyhow, bail};
use trajguide_core::nn::Activation;

use super::source::{SourceLayer, SourceModel};

/// The largest tensor constant folding may create (elements), so that a garbled file cannot ask
/// for unbounded memory through broadcasting.
const MAX_FOLDED: usize = 1 << 24;

/// The elements constant folding and layer weights may allocate in all, beyond twice the file
/// size (which legitimate models never need).
const BUDGET: usize = 1 << 24;

/// The highest tensor rank accepted.
const MAX_RANK: usize = 64;

/// How deep constant expressions are remembered (enough for the BatchNorm pattern).
const MAX_EXPR_DEPTH: u8 = 8;

// ---------------------------------------------------------------------------------------------
// Protobuf wire format.

/// One field value.
enum Wire<'a> {
    Varint(u64),
    Fixed64(u64),
    Bytes(&'a [u8]),
    Fixed32(u32),
}

fn varint(buf: &[u8], pos: &mut usize) -> Result<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let &b = buf.get(*pos).context("truncated varint")?;
        *pos += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    bail!("varint longer than 10 bytes")
}

fn take<'a>(buf: &'a [u8], pos: &mut usize, n: usize) -> Result<&'a [u8]> {
    let end = pos
        .checked_add(n)
        .filter(|&e| e <= buf.len())
        .context("truncated field")?;
    let s = buf.get(*pos..end).context("truncated field")?;
    *pos = end;
    Ok(s)
}

/// The fields of one message, in file order.
struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

fn fields(buf: &[u8]) -> Fields<'_> {
    Fields { buf, pos: 0 }
}

impl<'a> Fields<'a> {
    fn field(&mut self) -> Result<(u64, Wire<'a>)> {
        let key = varint(self.buf, &mut self.pos)?;
        let number = key >> 3;
        if number == 0 {
            bail!("field number 0");
        }
        let value = match key & 7 {
            0 => Wire::Varint(varint(self.buf, &mut self.pos)?),
            1 => {
                let b: [u8; 8] = take(self.buf, &mut self.pos, 8)?.try_into()?;
                Wire::Fixed64(u64::from_le_bytes(b))
            }
            2 => {
                let n = usize::try_from(varint(self.buf, &mut self.pos)?)?;
                Wire::Bytes(take(self.buf, &mut self.pos, n)?)
            }
            5 => {
                let b: [u8; 4] = take(self.buf, &mut self.pos, 4)?.try_into()?;
                Wire::Fixed32(u32::from_le_bytes(b))
            }
            w => bail!("unsupported protobuf wire type {w}"),
        };
        Ok((number, value))
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<(u64, Wire<'a>)>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.buf.len() {
            return None;
        }
        let r = self.field();
        if r.is_err() {
            self.pos = self.buf.len();
        }
        Some(r)
    }
}

impl<'a> Wire<'a> {
    fn int(&self) -> Result<i64> {
        match self {
            Wire::Varint(v) => Ok(*v as i64),
            _ => bail!("malformed integer field"),
        }
    }

    fn float(&self) -> Result<f32> {
        match self {
            Wire::Fixed32(v) => Ok(f32::from_bits(*v)),
            _ => bail!("malformed float field"),
        }
    }

    fn bytes(&self) -> Result<&'a [u8]> {
        match self {
            Wire::Bytes(b) => Ok(b),
            _ => bail!("malformed length-delimited field"),
        }
    }

    fn string(&self) -> Result<String> {
        Ok(String::from_utf8_lossy(self.bytes()?).into_owned())
    }

    /// A repeated varint field, packed or not.
    fn ints(&self, out: &mut Vec<i64>) -> Result<()> {
        match self {
            Wire::Varint(v) => out.push(*v as i64),
            Wire::Bytes(b) => {
                let mut pos = 0;
                while pos < b.len() {
                    out.push(varint(b, &mut pos)? as i64);
                }
            }
            _ => bail!("malformed repeated integer field"),
        }
        Ok(())
    }

    /// A repeated float field, packed or not.
    fn floats(&self, out: &mut Vec<f32>) -> Result<()> {
        match self {
            Wire::Fixed32(v) => out.push(f32::from_bits(*v)),
            Wire::Bytes(b) if b.len() % 4 == 0 => out.extend(
                b.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
            ),
            _ => bail!("malformed repeated float field"),
        }
        Ok(())
    }

    /// A repeated double field, packed or not.
    fn doubles(&self, out: &mut Vec<f64>) -> Result<()> {
        match self {
            Wire::Fixed64(v) => out.push(f64::from_bits(*v)),
            Wire::Bytes(b) if b.len() % 8 == 0 => out.extend(
                b.chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
            ),
            _ => bail!("malformed repeated double field"),
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The onnx.proto subset.

/// `TensorProto`.
#[derive(Default)]
struct TensorMsg<'a> {
    name: String,          // 8
    dims: Vec<i64>,        // 1
    data_type: i64,        // 2
    raw: Option<&'a [u8]>, // 9
    floats: Vec<f32>,      // 4
    int32s: Vec<i64>,      // 5
    int64s: Vec<i64>,      // 7
    doubles: Vec<f64>,     // 10
    external: bool,        // 3 (segment), 13 (external_data), 14 (data_location)
}

fn tensor_msg(buf: &[u8]) -> Result<TensorMsg<'_>> {
    let mut t = TensorMsg::default();
    for f in fields(buf) {
        let (n, w) = f?;
        match n {
            1 => w.ints(&mut t.dims)?,
            2 => t.data_type = w.int()?,
            3 | 13 => t.external = true,
            4 => w.floats(&mut t.floats)?,
            5 => w.ints(&mut t.int32s)?,
            7 => w.ints(&mut t.int64s)?,
            8 => t.name = w.string()?,
            9 => t.raw = Some(w.bytes()?),
            10 => w.doubles(&mut t.doubles)?,
            14 => t.external |= w.int()? == 1,
            _ => {}
        }
    }
    Ok(t)
}

/// `AttributeProto`.
#[derive(Default)]
struct AttrMsg<'a> {
    name: String,             // 1
    f: Option<f32>,           // 2
    i: Option<i64>,           // 3
    s: Option<String>,        // 4
    t: Option<TensorMsg<'a>>, // 5
    floats: Vec<f32>,         // 7
    ints: Vec<i64>,           // 8
}

fn attr_msg(buf: &[u8]) -> Result<AttrMsg<'_>> {
    let mut a = AttrMsg::default();
    for f in fields(buf) {
        let (n, w) = f?;
        match n {
            1 => a.name = w.string()?,
            2 => a.f = Some(w.float()?),
            3 => a.i = Some(w.int()?),
            4 => a.s = Some(w.string()?),
            5 => a.t = Some(tensor_msg(w.bytes()?)?),
            7 => w.floats(&mut a.floats)?,
            8 => w.ints(&mut a.ints)?,
            _ => {}
        }
    }
    Ok(a)
}

/// `NodeProto`.
#[derive(Default)]
struct NodeMsg<'a> {
    inputs: Vec<String>,     // 1
    outputs: Vec<String>,    // 2
    name: String,            // 3
    op: String,              // 4
    attrs: Vec<AttrMsg<'a>>, // 5
    domain: String,          // 7
}

fn node_msg(buf: &[u8]) -> Result<NodeMsg<'_>> {
    let mut n = NodeMsg::default();
    for f in fields(buf) {
        let (k, w) = f?;
        match k {
            1 => n.inputs.push(w.string()?),
            2 => n.outputs.push(w.string()?),
            3 => n.name = w.string()?,
            4 => n.op = w.string()?,
            5 => n.attrs.push(attr_msg(w.bytes()?)?),
            7 => n.domain = w.string()?,
            _ => {}
        }
    }
    Ok(n)
}

impl<'a> NodeMsg<'a> {
    fn attr(&self, name: &str) -> Option<&AttrMsg<'a>> {
        self.attrs.iter().rev().find(|a| a.name == name)
    }

    fn int(&self, name: &str) -> Option<i64> {
        self.attr(name).and_then(|a| a.i)
    }

    fn float(&self, name: &str) -> Option<f32> {
        self.attr(name).and_then(|a| a.f)
    }

    fn ints(&self, name: &str) -> Option<&[i64]> {
        self.attr(name).map(|a| a.ints.as_slice())
    }

    fn string(&self, name: &str) -> Option<&str> {
        self.attr(name).and_then(|a| a.s.as_deref())
    }

    /// `node `name` (Op)` for error messages.
    fn label(&self) -> String {
        if !self.name.is_empty() {
            format!("node `{}` ({})", self.name, self.op)
        } else if let Some(o) = self.outputs.first() {
            format!("node {} with output `{o}`", self.op)
        } else {
            format!("unnamed {} node", self.op)
        }
    }

    /// A name for the layer the node becomes.
    fn layer_name(&self) -> String {
        if !self.name.is_empty() {
            self.name.clone()
        } else {
            self.outputs
                .first()
                .cloned()
                .unwrap_or_else(|| self.op.clone())
        }
    }
}

/// `ValueInfoProto` down to `TypeProto.tensor_type`: element type and dims (`None` for a
/// symbolic or missing dimension); `dims` is `None` when there is no shape.
#[derive(Default)]
struct ValueInfoMsg {
    name: String,
    elem_type: Option<i64>,
    dims: Option<Vec<Option<i64>>>,
}

fn value_info_msg(buf: &[u8]) -> Result<ValueInfoMsg> {
    let mut v = ValueInfoMsg::default();
    for f in fields(buf) {
        let (n, w) = f?;
        match n {
            1 => v.name = w.string()?,
            2 => {
                for f in fields(w.bytes()?) {
                    let (n, w) = f?;
                    if n != 1 {
                        continue; // not a tensor type
                    }
                    for f in fields(w.bytes()?) {
                        let (n, w) = f?;
                        match n {
                            1 => v.elem_type = Some(w.int()?),
                            2 => {
                                let mut dims = Vec::new();
                                for f in fields(w.bytes()?) {
                                    let (n, w) = f?;
                                    if n != 1 {
                                        continue;
                                    }
                                    let mut d = None;
                                    for f in fields(w.bytes()?) {
                                        let (n, w) = f?;
                                        if n == 1 {
                                            d = Some(w.int()?);
                                        }
                                    }
                                    dims.push(d);
                                }
                                v.dims = Some(dims);
                            }
                            _ => {}
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok(v)
}

/// `GraphProto`.
#[derive(Default)]
struct GraphMsg<'a> {
    nodes: Vec<NodeMsg<'a>>,          // 1
    initializers: Vec<TensorMsg<'a>>, // 5
    inputs: Vec<ValueInfoMsg>,        // 11
    outputs: Vec<ValueInfoMsg>,       // 12
}

fn graph_msg(buf: &[u8]) -> Result<GraphMsg<'_>> {
    let mut g = GraphMsg::default();
    for f in fields(buf) {
        let (n, w) = f?;
        match n {
            1 => g.nodes.push(node_msg(w.bytes()?)?),
            5 => g.initializers.push(tensor_msg(w.bytes()?)?),
            11 => g.inputs.push(value_info_msg(w.bytes()?)?),
            12 => g.outputs.push(value_info_msg(w.bytes()?)?),
            _ => {}
        }
    }
    Ok(g)
}

/// `ModelProto.graph` (7), and the version of the default operator set from
/// `ModelProto.opset_import` (8: `OperatorSetIdProto` domain 1, version 2).
fn model_graph(buf: &[u8]) -> Result<(Option<GraphMsg<'_>>, Option<i64>)> {
    let mut graph = None;
    let mut opset = None;
    for f in fields(buf) {
        let (n, w) = f?;
        match n {
            7 => graph = Some(w.bytes()?),
            8 => {
                let (mut domain, mut version) = (String::new(), None);
                for f in fields(w.bytes()?) {
                    let (n, w) = f?;
                    match n {
                        1 => domain = w.string()?,
                        2 => version = Some(w.int()?),
                        _ => {}
                    }
                }
                if domain.is_empty() || domain == "ai.onnx" {
                    opset = version;
                }
            }
            _ => {}
        }
    }
    Ok((graph.map(graph_msg).transpose()?, opset))
}

// ---------------------------------------------------------------------------------------------
// Values of the abstract interpreter.

/// What an axis of the activation holds, in Keras terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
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
struct Act {
    /// Which operator produced it (to refuse branches).
    seq: usize,
    /// Role of each ONNX axis.
    roles: Vec<Role>,
    /// Keras rows (1 for a vector).
    rows: usize,
    /// Keras columns / features.
    cols: usize,
}

impl Act {
    fn size(&self, r: Role) -> Option<usize> {
        match r {
            Role::Row => Some(self.rows),
            Role::Col => Some(self.cols),
            Role::One => Some(1),
            Role::Batch => None,
        }
    }

    fn is_matrix(&self) -> bool {
        self.roles.contains(&Role::Row)
    }

    /// Laid out like the Keras tensor (batch, [rows,] cols), up to size-1 axes.
    fn canonical(&self) -> bool {
        let core: Vec<Role> = self
            .roles
            .iter()
            .copied()
            .filter(|&r| r != Role::One)
            .collect();
        core == [Role::Batch, Role::Col] || core == [Role::Batch, Role::Row, Role::Col]
    }

    fn shape(&self) -> Vec<IDim> {
        self.roles
            .iter()
            .map(|&r| match self.size(r) {
                Some(n) => IDim::N(n as i64),
                None => IDim::Batch,
            })
            .collect()
    }

    fn describe(&self) -> String {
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
enum IDim {
    N(i64),
    Batch,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum UnOp {
    Neg,
    Sqrt,
    Recip,
}

/// How a float constant was computed (for recognising unfolded BatchNorms).
#[derive(Clone)]
enum Expr {
    Leaf,
    Bin(BinOp, Rc<Floats>, Rc<Floats>),
    Un(UnOp, Rc<Floats>),
}

/// A float constant; `data.len()` is the product of `dims`.
struct Floats {
    dims: Vec<usize>,
    data: Vec<f32>,
    expr: Expr,
    depth: u8,
}

impl Floats {
    fn leaf(dims: Vec<usize>, data: Vec<f32>) -> Rc<Floats> {
        Rc::new(Floats {
            dims,
            data,
            expr: Expr::Leaf,
            depth: 0,
        })
    }

    fn computed(dims: Vec<usize>, data: Vec<f32>, expr: Expr) -> Rc<Floats> {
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
    fn redimensioned(&self, dims: Vec<usize>) -> Rc<Floats> {
        Rc::new(Floats {
            dims,
            data: self.data.clone(),
            expr: self.expr.clone(),
            depth: self.depth,
        })
    }

    /// The values as a vector of `n`, when at most one axis is longer than 1.
    fn vector(&self, n: usize) -> Option<Vec<f32>> {
        (self.data.len() == n && self.dims.iter().filter(|&&d| d != 1).count() <= 1)
            .then(|| self.data.clone())
    }
}

/// An integer constant (shapes, axes, indices).
struct Ints {
    dims: Vec<usize>,
    data: Vec<IDim>,
}

#[derive(Clone)]
enum Val {
    Act(Act),
    F(Rc<Floats>),
    I(Rc<Ints>),
    /// A tensor that cannot be used, and why.
    Bad(Rc<str>),
}

fn count(dims: &[usize]) -> Option<usize> {
    dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
}

/// Decodes an initializer or a `Constant`'s tensor.
fn tensor_val(t: &TensorMsg<'_>) -> Result<Val> {
    let name = &t.name;
    if t.external {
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
        match t.raw {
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
    Ok(match t.data_type {
        1 => {
            let data = match raw(4, t.floats.len())? {
                Some(r) => r
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                None => t.floats.clone(),
            };
            Val::F(Floats::leaf(dims.clone(), data))
        }
        11 => {
            let data = match raw(8, t.doubles.len())? {
                Some(r) => r
                    .chunks_exact(8)
                    .map(|c| {
                        f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
                    })
                    .collect(),
                None => t.doubles.iter().map(|&v| v as f32).collect(),
            };
            Val::F(Floats::leaf(dims.clone(), data))
        }
        7 => ints(match raw(8, t.int64s.len())? {
            Some(r) => r
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            None => t.int64s.clone(),
        }),
        6 => ints(match raw(4, t.int32s.len())? {
            Some(r) => r
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            None => t.int32s.iter().map(|&v| i64::from(v as i32)).collect(),
        }),
        9 => ints(match raw(1, t.int32s.len())? {
            Some(r) => r.iter().map(|&b| i64::from(b != 0)).collect(),
            None => t.int32s.iter().map(|&v| i64::from(v != 0)).collect(),
        }),
        other => bail!(
            "tensor `{name}` has ONNX data type {other}; only FLOAT, DOUBLE, INT32, INT64 and BOOL \
             are supported"
        ),
    })
}

// ---------------------------------------------------------------------------------------------
// Shape helpers shared by constants and the activation.

/// Normalises a possibly negative axis of a tensor of `rank`.
fn axis(a: i64, rank: usize) -> Result<usize> {
    let r = i64::try_from(rank)?;
    if a < -r || a >= r {
        bail!("axis {a} is out of range for rank {rank}");
    }
    Ok(usize::try_from(if a < 0 { a + r } else { a })?)
}

/// `perm` (default: reversed) validated as a permutation of `0..rank`.
fn permutation(perm: Option<&[i64]>, rank: usize) -> Result<Vec<usize>> {
    let p: Vec<usize> = match perm {
        Some(p) => p
            .iter()
            .map(|&x| usize::try_from(x).map_err(|_| anyhow!("perm {p:?} is not a permutation")))
            .collect::<Result<_>>()?,
        None => (0..rank).rev().collect(),
    };
    let mut seen = vec![false; rank];
    if p.len() != rank {
        bail!("perm {p:?} does not have {rank} entries");
    }
    for &x in &p {
        match seen.get_mut(x) {
            Some(s) if !*s => *s = true,
            _ => bail!("perm {p:?} is not a permutation"),
        }
    }
    Ok(p)
}

/// Sorted positions of the new axes of an `Unsqueeze` of a tensor of `rank`.
fn unsqueeze_positions(axes: &[i64], rank: usize) -> Result<Vec<usize>> {
    let out_rank = rank
        .checked_add(axes.len())
        .filter(|&r| r <= MAX_RANK)
        .context("too many axes")?;
    let mut pos = axes
        .iter()
        .map(|&a| axis(a, out_rank))
        .collect::<Result<Vec<_>>>()?;
    pos.sort_unstable();
    if pos.windows(2).any(|w| w[0] == w[1]) {
        bail!("repeated axes {axes:?}");
    }
    Ok(pos)
}

/// `items` with `fill` inserted so that it lands at the (sorted, distinct) `positions`.
fn insert_at<T: Copy>(items: &[T], positions: &[usize], fill: T) -> Vec<T> {
    let mut out = Vec::with_capacity(items.len() + positions.len());
    let (mut it, mut pos) = (items.iter(), positions.iter().peekable());
    for i in 0..items.len() + positions.len() {
        if pos.next_if(|&&p| p == i).is_some() {
            out.push(fill);
        } else if let Some(&x) = it.next() {
            out.push(x);
        }
    }
    out
}

/// `[start, end)` of the `Shape` operator's slicing attributes.
fn shape_range(len: usize, start: Option<i64>, end: Option<i64>) -> (usize, usize) {
    let l = len as i64;
    let clamp = |v: i64| {
        let v = if v < 0 { v.saturating_add(l) } else { v };
        v.clamp(0, l) as usize
    };
    let (s, e) = (clamp(start.unwrap_or(0)), clamp(end.unwrap_or(l)));
    (s, e.max(s))
}

fn transpose<T: Copy>(dims: &[usize], data: &[T], perm: &[usize]) -> Result<(Vec<usize>, Vec<T>)> {
    let r = dims.len();
    let mut strides = vec![1usize; r];
    for i in (0..r.saturating_sub(1)).rev() {
        strides[i] = strides[i + 1]
            .checked_mul(dims[i + 1])
            .context("tensor too large")?;
    }
    let out_dims: Vec<usize> = perm.iter().map(|&p| dims[p]).collect();
    let src_strides: Vec<usize> = perm.iter().map(|&p| strides[p]).collect();
    let mut out = Vec::with_capacity(data.len());
    let mut idx = vec![0usize; r];
    for _ in 0..data.len() {
        let off: usize = idx.iter().zip(&src_strides).map(|(i, s)| i * s).sum();
        out.push(*data.get(off).context("inconsistent tensor")?);
        for ax in (0..r).rev() {
            idx[ax] += 1;
            if idx[ax] < out_dims[ax] {
                break;
            }
            idx[ax] = 0;
        }
    }
    Ok((out_dims, out))
}

fn broadcast<A: Copy, B: Copy, C>(
    (ad, a): (&[usize], &[A]),
    (bd, b): (&[usize], &[B]),
    f: impl Fn(A, B) -> Result<C>,
) -> Result<(Vec<usize>, Vec<C>)> {
    let r = ad.len().max(bd.len());
    let pad = |d: &[usize]| {
        let mut v = vec![1; r - d.len()];
        v.extend_from_slice(d);
        v
    };
    let (pa, pb) = (pad(ad), pad(bd));
    let mut od = Vec::with_capacity(r);
    for (&x, &y) in pa.iter().zip(&pb) {
        od.push(if x == y || y == 1 {
            x
        } else if x == 1 {
            y
        } else {
            bail!("shapes {ad:?} and {bd:?} do not broadcast")
        });
    }
    let n = count(&od)
        .filter(|&n| n <= MAX_FOLDED)
        .with_context(|| format!("a constant of shape {od:?} is too large"))?;
    let strides = |p: &[usize]| {
        let mut s = vec![0usize; r];
        let mut acc = 1usize;
        for i in (0..r).rev() {
            s[i] = if p[i] == 1 { 0 } else { acc };
            acc = acc.saturating_mul(p[i]);
        }
        s
    };
    let (sa, sb) = (strides(&pa), strides(&pb));
    let mut idx = vec![0usize; r];
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let oa: usize = idx.iter().zip(&sa).map(|(i, s)| i * s).sum();
        let ob: usize = idx.iter().zip(&sb).map(|(i, s)| i * s).sum();
        let x = *a.get(oa).context("inconsistent tensor")?;
        let y = *b.get(ob).context("inconsistent tensor")?;
        out.push(f(x, y)?);
        for ax in (0..r).rev() {
            idx[ax] += 1;
            if idx[ax] < od[ax] {
                break;
            }
            idx[ax] = 0;
        }
    }
    Ok((od, out))
}

fn concat<T: Copy>(parts: &[(&[usize], &[T])], ax: i64) -> Result<(Vec<usize>, Vec<T>)> {
    let (first, _) = parts.first().context("Concat without inputs")?;
    let rank = first.len();
    let ax = axis(ax, rank)?;
    let mut out_dims = first.to_vec();
    out_dims[ax] = 0;
    for (d, _) in parts {
        if d.len() != rank
            || d.iter()
                .zip(first.iter())
                .enumerate()
                .any(|(i, (x, y))| i != ax && x != y)
        {
            bail!("cannot concatenate shapes {first:?} and {d:?} on axis {ax}");
        }
        out_dims[ax] = out_dims[ax].checked_add(d[ax]).context("too large")?;
    }
    let outer = count(&first[..ax]).context("too large")?;
    let inner = count(&first[ax + 1..]).context("too large")?;
    let total = count(&out_dims)
        .filter(|&n| n <= MAX_FOLDED)
        .context("concatenation too large")?;
    let mut out = Vec::with_capacity(total);
    for o in 0..outer {
        for (d, data) in parts {
            let chunk = d[ax] * inner;
            let s = data
                .get(o * chunk..(o + 1) * chunk)
                .context("inconsistent tensor")?;
            out.extend_from_slice(s);
        }
    }
    Ok((out_dims, out))
}

/// Resolves a `Reshape` target for a constant of `dims`.
fn reshape_dims(dims: &[usize], target: &[IDim], allowzero: bool) -> Result<Vec<usize>> {
    let total = count(dims).context("too large")?;
    if target.len() > MAX_RANK {
        bail!("target shape of rank {}", target.len());
    }
    let mut out = Vec::with_capacity(target.len());
    let mut infer = None;
    for (i, &t) in target.iter().enumerate() {
        out.push(match t {
            IDim::N(0) if !allowzero => *dims.get(i).context("0 copies a missing dimension")?,
            IDim::N(-1) if infer.is_none() => {
                infer = Some(i);
                1
            }
            IDim::N(v) if v >= 0 => usize::try_from(v)?,
            IDim::N(v) => bail!("invalid target dimension {v}"),
            IDim::Batch => bail!("a constant cannot be reshaped to the batch size"),
        });
    }
    let known = count(&out).context("too large")?;
    if let Some(i) = infer {
        if known == 0 || !total.is_multiple_of(known) {
            bail!("cannot reshape {dims:?} to {target:?}");
        }
        out[i] = total / known;
    } else if known != total {
        bail!("cannot reshape {dims:?} to {target:?}");
    }
    Ok(out)
}

fn plain_ints(v: &Ints, what: &str) -> Result<Vec<i64>> {
    v.data
        .iter()
        .map(|d| match d {
            IDim::N(x) => Ok(*x),
            IDim::Batch => bail!("{what} depends on the batch size"),
        })
        .collect()
}

fn input<'v>(ins: &'v [Option<Val>], i: usize, what: &str) -> Result<&'v Val> {
    ins.get(i)
        .and_then(Option::as_ref)
        .with_context(|| format!("{what} (input {i}) is missing"))
}

fn floats_at(ins: &[Option<Val>], i: usize, what: &str) -> Result<Rc<Floats>> {
    match input(ins, i, what)? {
        Val::F(f) => Ok(f.clone()),
        Val::I(_) => bail!("{what} (input {i}) is an integer tensor, expected floats"),
        _ => bail!("{what} (input {i}) must be a constant"),
    }
}

fn opt_floats_at(ins: &[Option<Val>], i: usize, what: &str) -> Result<Option<Rc<Floats>>> {
    match ins.get(i) {
        None | Some(None) => Ok(None),
        Some(Some(_)) => floats_at(ins, i, what).map(Some),
    }
}

fn ints_at(ins: &[Option<Val>], i: usize, what: &str) -> Result<Rc<Ints>> {
    match input(ins, i, what)? {
        Val::I(v) => Ok(v.clone()),
        Val::F(_) => bail!("{what} (input {i}) is a float tensor, expected integers"),
        _ => bail!("{what} (input {i}) must be a constant"),
    }
}

/// `axes` from the attribute (older opsets) or the input `i` (opset 13+).
fn axes_of(n: &NodeMsg<'_>, ins: &[Option<Val>], i: usize) -> Result<Option<Vec<i64>>> {
    if let Some(a) = n.ints("axes") {
        return Ok(Some(a.to_vec()));
    }
    match ins.get(i) {
        Some(Some(_)) => Ok(Some(plain_ints(&*ints_at(ins, i, "axes")?, "axes")?)),
        _ => Ok(None),
    }
}

// ---------------------------------------------------------------------------------------------
// Constant folding.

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

fn shape_val(shape: &[IDim], n: &NodeMsg<'_>) -> Val {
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
fn fold(n: &NodeMsg<'_>, ins: &[Option<Val>]) -> Result<Val> {
    let op = n.op.as_str();
    let x = || input(ins, 0, "the data");
    match op {
        "Constant" => {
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
        "Identity" => Ok(x()?.clone()),
        "Reshape" => {
            let target = ints_at(ins, 1, "the target shape")?;
            let allowzero = n.int("allowzero").unwrap_or(0) != 0;
            map_dims(x()?, |d| reshape_dims(d, &target.data, allowzero))
        }
        "Flatten" => {
            let ax = n.int("axis").unwrap_or(1);
            map_dims(x()?, |d| {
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
        "Unsqueeze" => {
            let axes = axes_of(n, ins, 1)?.context("`axes` is missing")?;
            map_dims(x()?, |d| {
                Ok(insert_at(d, &unsqueeze_positions(&axes, d.len())?, 1))
            })
        }
        "Squeeze" => {
            let axes = axes_of(n, ins, 1)?;
            map_dims(x()?, |d| match axes {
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
        "Transpose" => match x()? {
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
        },
        "Shape" => {
            let dims = match x()? {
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
        "Gather" => {
            let idx = ints_at(ins, 1, "the indices")?;
            let positions = plain_ints(&idx, "the indices")?;
            let gather = |dims: &[usize]| -> Result<Vec<usize>> {
                if dims.len() != 1 || axis(n.int("axis").unwrap_or(0), 1)? != 0 {
                    bail!("only gathering from a 1-D constant is supported");
                }
                positions.iter().map(|&p| axis(p, dims[0])).collect()
            };
            match x()? {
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
        "Concat" => {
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
        "Cast" => {
            let to = n.int("to").context("`to` is missing")?;
            match (x()?, to) {
                (Val::F(_), 1 | 11) | (Val::I(_), 6 | 7) => Ok(x()?.clone()),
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
        "Add" | "Sub" | "Mul" | "Div" => {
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
                    let (dims, data) =
                        broadcast((&a.dims, &a.data), (&b.dims, &b.data), |x, y| {
                            int_op(bop, x, y)
                        })?;
                    Ok(Val::I(Rc::new(Ints { dims, data })))
                }
                _ => bail!("mixed float and integer operands are not supported"),
            }
        }
        "Neg" | "Sqrt" | "Reciprocal" => match x()? {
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
        },
        _ => bail!("operator `{op}` is not supported (on constants)"),
    }
}

// ---------------------------------------------------------------------------------------------
// Recognising an unfolded BatchNorm: x · s + b with s = γ/√(σ²+ε), b = β − μ·s.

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

// ---------------------------------------------------------------------------------------------
// The graph walk.

/// A per-feature affine map being collected from `Mul`/`Add` nodes.
struct Affine {
    name: String,
    scale: Vec<f32>,
    shift: Vec<f32>,
    scale_src: Option<Rc<Floats>>,
    shift_src: Option<Rc<Floats>>,
    /// Still exactly one `Mul` followed by at most one `Add`.
    plain: bool,
}

impl Affine {
    fn into_layer(self) -> SourceLayer {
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

/// The layer still taking fused operators.
enum Open {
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

/// A constant broadcast against the activation as a vector along `feature` (or a scalar), and
/// the activation's roles after broadcasting (leading size-1 axes may be added).
fn per_feature(c: &Floats, a: &Act, feature: Role) -> Option<(Vec<f32>, Vec<Role>)> {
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

struct Builder {
    vals: HashMap<String, Val>,
    layers: Vec<SourceLayer>,
    open: Open,
    seq: usize,
    /// Elements that folding and layer weights may still allocate.
    budget: usize,
}

impl Builder {
    fn charge(&mut self, elements: usize) -> Result<()> {
        self.budget = self
            .budget
            .checked_sub(elements)
            .context("the model needs more memory than its file size justifies")?;
        Ok(())
    }

    /// Ends the open layer (an affine map becomes its BatchNorm).
    fn close(&mut self) {
        if let Open::Affine(af) = std::mem::replace(&mut self.open, Open::None) {
            self.layers.push(af.into_layer());
        }
    }

    fn push(&mut self, layer: SourceLayer) -> Result<()> {
        self.charge(layer.keras_parameters())?;
        self.close();
        self.layers.push(layer);
        Ok(())
    }

    fn push_linear(&mut self, layer: SourceLayer, feature: Role, bias: bool) -> Result<()> {
        self.push(layer)?;
        self.open = Open::Linear {
            index: self.layers.len() - 1,
            feature,
            bias,
            act: false,
        };
        Ok(())
    }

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

    fn node(&mut self, n: &NodeMsg<'_>) -> Result<Val> {
        if !n.domain.is_empty() && n.domain != "ai.onnx" {
            bail!("operator domain `{}` is not supported", n.domain);
        }
        let mut ins = Vec::with_capacity(n.inputs.len());
        for name in &n.inputs {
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
                n.op
            ),
        }
    }

    /// A node reading the activation (input `at`).
    fn on_act(&mut self, n: &NodeMsg<'_>, ins: &[Option<Val>], at: usize, a: Act) -> Result<Val> {
        let op = n.op.as_str();
        if op == "Shape" {
            return Ok(shape_val(&a.shape(), n));
        }
        if a.seq != self.seq {
            bail!(
                "reads an earlier activation than the latest one: only sequential graphs are \
                 supported"
            );
        }
        let first = || -> Result<()> {
            if at != 0 {
                bail!("the activation must be its first input");
            }
            Ok(())
        };
        let name = n.layer_name();
        let shape = a.describe();
        let mut out = a.clone();
        match op {
            "Identity" => {}
            "Dropout" => {
                first()?;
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
                self.push(SourceLayer::Dropout { rate })?;
            }
            "Transpose" => {
                first()?;
                let perm = permutation(n.ints("perm"), a.roles.len())?;
                out.roles = perm.iter().map(|&p| a.roles[p]).collect();
            }
            "Unsqueeze" => {
                first()?;
                let axes = axes_of(n, ins, 1)?.context("`axes` is missing")?;
                out.roles = insert_at(
                    &a.roles,
                    &unsqueeze_positions(&axes, a.roles.len())?,
                    Role::One,
                );
            }
            "Squeeze" => {
                first()?;
                let drop: Vec<usize> = match axes_of(n, ins, 1)? {
                    Some(axes) => axes
                        .iter()
                        .map(|&x| axis(x, a.roles.len()))
                        .collect::<Result<_>>()?,
                    None => (0..a.roles.len())
                        .filter(|&i| a.size(a.roles[i]) == Some(1))
                        .collect(),
                };
                for &i in &drop {
                    match a.roles[i] {
                        Role::One => {}
                        r if a.size(r) == Some(1) => bail!(
                            "squeezes axis {i} of {shape}, a size-1 feature axis, which is not \
                             supported"
                        ),
                        _ => bail!("axis {i} of {shape} is not of size 1"),
                    }
                }
                out.roles = a
                    .roles
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| !drop.contains(i))
                    .map(|(_, &r)| r)
                    .collect();
            }
            "Reshape" => {
                first()?;
                let target = ints_at(ins, 1, "the target shape")?;
                let allowzero = n.int("allowzero").unwrap_or(0) != 0;
                self.reshape(&a, &mut out, &target.data, allowzero)?;
            }
            "Flatten" => {
                first()?;
                if !a.canonical() {
                    bail!("flattening the transposed activation {shape} is not supported");
                }
                let r = a.roles.len();
                let ax = n.int("axis").unwrap_or(1);
                let ax = if ax == r as i64 { r } else { axis(ax, r)? };
                if !a.roles[..ax].contains(&Role::Batch) {
                    bail!("Flatten at axis {ax} of {shape} does not keep the batch axis apart");
                }
                if a.roles[..ax]
                    .iter()
                    .any(|&r| r != Role::Batch && r != Role::One)
                {
                    bail!("Flatten at axis {ax} of {shape} merges features into the batch axis");
                }
                out.roles = vec![Role::Batch, Role::Col];
                out.rows = 1;
                out.cols = a.rows.checked_mul(a.cols).context("too large")?;
                if a.is_matrix() {
                    self.push(SourceLayer::Flatten)?;
                }
            }
            "MatMul" => {
                first()?;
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
                        name,
                        inputs: ni,
                        outputs: no,
                        kernel: w.data.clone(),
                        bias: vec![0.0; no],
                        activation: Activation::Linear,
                    },
                    Role::Col,
                    false,
                )?;
            }
            "Gemm" => {
                first()?;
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
                        let (v, _) = per_feature(&c, &out, Role::Col)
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
                        name,
                        inputs: ni,
                        outputs: no,
                        kernel,
                        bias,
                        activation: Activation::Linear,
                    },
                    Role::Col,
                    has_bias,
                )?;
            }
            "Conv" => {
                first()?;
                self.conv(n, ins, &a, &mut out, name)?;
            }
            "MaxPool" => {
                first()?;
                self.max_pool(n, &a, &mut out)?;
            }
            "BatchNormalization" => {
                first()?;
                if a.roles.get(1) != Some(&Role::Col) {
                    bail!(
                        "normalises axis 1 of {shape}, which is not the last axis of the Keras \
                         activation"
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
                    name,
                };
                self.push(layer)?;
            }
            "Relu" | "Softsign" => {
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
                    }
                    _ => bail!(
                        "`{op}` must directly follow a MatMul, Gemm or Conv (and its bias Add): \
                         an activation elsewhere is not supported"
                    ),
                }
            }
            "Add" | "Sub" | "Mul" => {
                if ins.len() != 2 {
                    bail!("expected 2 inputs");
                }
                if op == "Sub" && at != 0 {
                    bail!("subtracting the activation from a constant is not supported");
                }
                let c = floats_at(ins, 1 - at, "the constant operand")?;
                out.roles = self.affine(op, &c, &a, name)?;
            }
            other => bail!("operator `{other}` is not supported on the activation"),
        }
        self.seq += 1;
        out.seq = self.seq;
        Ok(Val::Act(out))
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

    fn reshape(&mut self, a: &Act, out: &mut Act, target: &[IDim], allowzero: bool) -> Result<()> {
        let shape = a.describe();
        if !a.canonical() {
            bail!("reshaping the transposed activation {shape} is not supported");
        }
        let total = a.rows.checked_mul(a.cols).context("too large")?;
        if target.len() > MAX_RANK {
            bail!("target shape of rank {}", target.len());
        }
        let input = a.shape();
        // Resolve 0 (copy) and -1 (infer); `None` marks the inferred entry.
        let mut dims: Vec<Option<IDim>> = Vec::with_capacity(target.len());
        let mut inferred = false;
        for (i, &t) in target.iter().enumerate() {
            dims.push(match t {
                IDim::N(0) if !allowzero => {
                    Some(*input.get(i).context("0 copies a missing dimension")?)
                }
                IDim::N(-1) if !inferred => {
                    inferred = true;
                    None
                }
                IDim::N(v) if v > 0 => Some(IDim::N(v)),
                IDim::Batch => Some(IDim::Batch),
                IDim::N(v) => bail!("target dimension {v} is not supported"),
            });
        }
        let fixed = dims
            .iter()
            .try_fold(1usize, |acc, d| match d {
                Some(IDim::N(v)) => usize::try_from(*v).ok().and_then(|v| acc.checked_mul(v)),
                _ => Some(acc),
            })
            .context("target shape too large")?;
        let batches = dims.iter().filter(|d| **d == Some(IDim::Batch)).count();
        let resolved: Vec<IDim> = match (batches, dims.iter().position(Option::is_none)) {
            (1, Some(i)) => {
                if fixed == 0 || !total.is_multiple_of(fixed) {
                    bail!("cannot reshape {shape} to {target:?}");
                }
                let mut d: Vec<IDim> = dims.iter().map(|d| d.unwrap_or(IDim::N(0))).collect();
                d[i] = IDim::N(i64::try_from(total / fixed)?);
                d
            }
            (1, None) => dims.iter().flatten().copied().collect(),
            (0, Some(i)) if fixed == total => {
                let mut d: Vec<IDim> = dims.iter().map(|d| d.unwrap_or(IDim::N(0))).collect();
                d[i] = IDim::Batch;
                d
            }
            _ => bail!("reshaping {shape} to {target:?} does not keep the batch axis"),
        };
        let b = resolved
            .iter()
            .position(|&d| d == IDim::Batch)
            .context("the batch axis is lost")?;
        let size = |d: &IDim| match d {
            IDim::N(v) => usize::try_from(*v).unwrap_or(0),
            IDim::Batch => 0,
        };
        if resolved[..b].iter().any(|d| size(d) != 1) {
            bail!("reshaping {shape} to {target:?} moves features before the batch axis");
        }
        let after: Vec<usize> = resolved[b + 1..].iter().map(size).collect();
        if count(&after) != Some(total) {
            bail!("cannot reshape {shape} to {target:?}");
        }
        let mut roles = vec![Role::One; b];
        roles.push(Role::Batch);
        match after[..] {
            [] => bail!("reshaping {shape} to {target:?} leaves no feature axis"),
            [c] => {
                roles.push(Role::Col);
                *out = Act {
                    roles,
                    rows: 1,
                    cols: c,
                    ..a.clone()
                };
                if a.is_matrix() {
                    self.push(SourceLayer::Flatten)?;
                }
            }
            [ref lead @ .., r, c] => {
                if lead.iter().any(|&d| d != 1) {
                    bail!("reshaping to {target:?} (more than two feature axes) is not supported");
                }
                roles.extend(std::iter::repeat_n(Role::One, lead.len()));
                roles.extend([Role::Row, Role::Col]);
                let same = a.is_matrix() && (a.rows, a.cols) == (r, c);
                *out = Act {
                    roles,
                    rows: r,
                    cols: c,
                    ..a.clone()
                };
                if !same {
                    self.push(SourceLayer::Reshape { shape: (r, c) })?;
                }
            }
        }
        Ok(())
    }

    fn conv(
        &mut self,
        n: &NodeMsg<'_>,
        ins: &[Option<Val>],
        a: &Act,
        out: &mut Act,
        name: String,
    ) -> Result<()> {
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
        match n.string("auto_pad").unwrap_or("NOTSET") {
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

    fn max_pool(&mut self, n: &NodeMsg<'_>, a: &Act, out: &mut Act) -> Result<()> {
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
        match n.string("auto_pad").unwrap_or("NOTSET") {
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

/// Reads an ONNX model file's bytes into a source model.
pub fn read(bytes: &[u8]) -> Result<SourceModel> {
    let (graph, opset) = model_graph(bytes).map_err(|e| anyhow!("not an ONNX model: {e:#}"))?;
    let graph = graph.context("not an ONNX model: no graph")?;
    match opset {
        Some(v) if v >= 1 => {}
        Some(v) => bail!("not an ONNX model: operator set version {v}"),
        None => bail!("not an ONNX model: no opset_import for the default (ai.onnx) domain"),
    }
    let mut vals = HashMap::new();
    let mut constants = HashSet::new();
    for t in &graph.initializers {
        let v = tensor_val(t).unwrap_or_else(|e| Val::Bad(format!("{e:#}").into()));
        constants.insert(t.name.clone());
        vals.insert(t.name.clone(), v);
    }
    let real: Vec<&ValueInfoMsg> = graph
        .inputs
        .iter()
        .filter(|i| !constants.contains(&i.name))
        .collect();
    let [input] = real[..] else {
        bail!(
            "the graph has {} inputs besides its initializers, expected 1",
            real.len()
        );
    };
    let iname = &input.name;
    if input.elem_type.is_some_and(|t| t != 1) {
        bail!("graph input `{iname}` is not FLOAT");
    }
    let dims = input
        .dims
        .as_ref()
        .with_context(|| format!("graph input `{iname}` has no shape"))?;
    let fixed = |d: &Option<i64>| {
        d.and_then(|v| usize::try_from(v).ok())
            .filter(|&v| v > 0)
            .with_context(|| format!("graph input `{iname}` has shape {dims:?}: unknown sizes"))
    };
    let mut layers = Vec::new();
    let act = match dims[..] {
        [_, c] => Act {
            seq: 0,
            roles: vec![Role::Batch, Role::Col],
            rows: 1,
            cols: fixed(&c)?,
        },
        [_, r, c] => {
            let (r, c) = (fixed(&r)?, fixed(&c)?);
            layers.push(SourceLayer::Reshape { shape: (r, c) });
            Act {
                seq: 0,
                roles: vec![Role::Batch, Role::Row, Role::Col],
                rows: r,
                cols: c,
            }
        }
        _ => bail!(
            "graph input `{iname}` has rank {}: only (batch, features) and (batch, rows, cols) \
             are supported",
            dims.len()
        ),
    };
    let inputs = act.rows.checked_mul(act.cols).context("input too large")?;
    vals.insert(iname.clone(), Val::Act(act));
    let mut b = Builder {
        vals,
        layers,
        open: Open::None,
        seq: 0,
        budget: BUDGET.saturating_add(bytes.len().saturating_mul(2)),
    };
    for n in &graph.nodes {
        let out = b
            .node(n)
            .map_err(|e| anyhow!("ONNX {}: {e:#}", n.label()))?;
        let mut outs = n.outputs.iter();
        if let Some(o) = outs.next()
            && !o.is_empty()
        {
            b.vals.insert(o.clone(), out);
        }
        for (i, o) in outs.enumerate() {
            if !o.is_empty() {
                let why = format!("output {} of {} is not supported", i + 1, n.label());
                b.vals.insert(o.clone(), Val::Bad(why.into()));
            }
        }
    }
    b.close();
    let [output] = &graph.outputs[..] else {
        bail!("the graph has {} outputs, expected 1", graph.outputs.len());
    };
    let oname = &output.name;
    match b.vals.get(oname) {
        Some(Val::Act(a)) if a.seq == b.seq => {
            if !a.canonical() {
                bail!(
                    "graph output `{oname}` is the activation {} in a transposed layout",
                    a.describe()
                );
            }
        }
        Some(Val::Act(_)) => bail!("graph output `{oname}` is not the last activation"),
        Some(_) => bail!("graph output `{oname}` does not depend on the input"),
        None => bail!("graph output `{oname}` is not produced by any node"),
    }
    if b.layers.is_empty() {
        bail!("the graph has no layers");
    }
    Ok(SourceModel {
        inputs,
        layers: b.layers,
    })
}
