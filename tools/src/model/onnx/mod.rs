//! ONNX model files read into a source model.
//!
//! The reader is layered, each module using only those before it:
//!
//! 1. `wire` — the file decoded by message types generated at build time (prost) from
//!    `tools/proto/onnx.proto`, the subset of ONNX's `onnx.proto` the conversion needs
//!    (`ModelProto.graph`; `GraphProto` nodes, initializers, inputs and outputs; `NodeProto`;
//!    `AttributeProto`; `TensorProto` with `raw_data` or the typed `*_data` fields;
//!    `ValueInfoProto` down to the tensor shape). Everything else in the file is skipped.
//! 2. `value` and `shape` — the interpreter's values (the activation, constants) and the
//!    shape arithmetic on them; `fold` — constant folding.
//! 3. `batchnorm` — per-feature affine maps and the unfolded-BatchNorm pattern.
//! 4. `graph`, with `layout` and `layers` — the graph walk mapping operators onto layers.
//!
//! The graph's one input is `(batch, features)`, `(batch, rows, cols)` (a leading Reshape
//! layer) or `(batch, rows, cols, 1)` (the same, with a size-1 axis); it is walked in its
//! (topological) node order by an abstract interpreter:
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

mod batchnorm;
mod fold;
mod graph;
mod layers;
mod layout;
mod shape;
mod value;
mod wire;

use std::collections::{HashMap, HashSet};

use anyhow::{Context, Result, anyhow, bail};

use super::source::{SourceLayer, SourceModel};
use graph::{Builder, Open};
use value::{Act, Role, Val, tensor_val};
use wire::{DataType, ValueInfoProto};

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

/// Reads an ONNX model file's bytes into a source model.
pub fn read(bytes: &[u8]) -> Result<SourceModel> {
    let (graph, opset) = wire::decode(bytes).map_err(|e| anyhow!("not an ONNX model: {e:#}"))?;
    let graph = graph.context("not an ONNX model: no graph")?;
    match opset {
        Some(v) if v >= 1 => {}
        Some(v) => bail!("not an ONNX model: operator set version {v}"),
        None => bail!("not an ONNX model: no opset_import for the default (ai.onnx) domain"),
    }
    let mut vals = HashMap::new();
    let mut constants = HashSet::new();
    for t in &graph.initializer {
        let v = tensor_val(t).unwrap_or_else(|e| Val::Bad(format!("{e:#}").into()));
        constants.insert(t.name().to_owned());
        vals.insert(t.name().to_owned(), v);
    }
    let real: Vec<&ValueInfoProto> = graph
        .input
        .iter()
        .filter(|i| !constants.contains(i.name()))
        .collect();
    let [input] = real[..] else {
        bail!(
            "the graph has {} inputs besides its initializers, expected 1",
            real.len()
        );
    };
    let iname = input.name();
    if input
        .elem_type()
        .is_some_and(|t| t != DataType::Float as i32)
    {
        bail!("graph input `{iname}` is not FLOAT");
    }
    let dims = input
        .dims()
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
        // (batch, rows, cols, 1): a Keras channels-last image of one channel.
        [_, r, c, one] if fixed(&one)? == 1 => {
            let (r, c) = (fixed(&r)?, fixed(&c)?);
            layers.push(SourceLayer::Reshape { shape: (r, c) });
            Act {
                seq: 0,
                roles: vec![Role::Batch, Role::Row, Role::Col, Role::One],
                rows: r,
                cols: c,
            }
        }
        _ => bail!(
            "graph input `{iname}` has shape {dims:?}: only (batch, features), (batch, rows, \
             cols) and (batch, rows, cols, 1) are supported"
        ),
    };
    let inputs = act.rows.checked_mul(act.cols).context("input too large")?;
    vals.insert(iname.to_owned(), Val::Act(act));
    let mut b = Builder {
        vals,
        layers,
        open: Open::None,
        seq: 0,
        budget: BUDGET.saturating_add(bytes.len().saturating_mul(2)),
    };
    for n in &graph.node {
        let out = b
            .node(n)
            .map_err(|e| anyhow!("ONNX {}: {e:#}", n.label()))?;
        let mut outs = n.output.iter();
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
    let [output] = &graph.output[..] else {
        bail!("the graph has {} outputs, expected 1", graph.output.len());
    };
    let oname = output.name();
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
