//! Operators that move the activation's axes without computing: `Transpose`, `Unsqueeze`,
//! `Squeeze` (new axis roles only), and `Reshape` and `Flatten` (which become Keras Reshape or
//! Flatten layers when the Keras shape changes).

use anyhow::{Context, Result, bail};

use super::super::source::SourceLayer;
use super::MAX_RANK;
use super::graph::Builder;
use super::shape::{axis, insert_at, permutation, unsqueeze_positions};
use super::value::{Act, IDim, Role, Val, axes_of, count};
use super::wire::NodeProto;

/// The roles after a `Transpose` of the activation.
pub(super) fn transposed(n: &NodeProto, a: &Act) -> Result<Vec<Role>> {
    let perm = permutation(n.ints("perm"), a.roles.len())?;
    Ok(perm.iter().map(|&p| a.roles[p]).collect())
}

/// The roles after an `Unsqueeze` of the activation: new size-1 axes.
pub(super) fn unsqueezed(n: &NodeProto, ins: &[Option<Val>], a: &Act) -> Result<Vec<Role>> {
    let axes = axes_of(n, ins, 1)?.context("`axes` is missing")?;
    Ok(insert_at(
        &a.roles,
        &unsqueeze_positions(&axes, a.roles.len())?,
        Role::One,
    ))
}

/// The roles after a `Squeeze` of the activation, which may drop inserted size-1 axes only.
pub(super) fn squeezed(n: &NodeProto, ins: &[Option<Val>], a: &Act) -> Result<Vec<Role>> {
    let shape = a.describe();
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
            r if a.size(r) == Some(1) => {
                bail!("squeezes axis {i} of {shape}, a size-1 feature axis, which is not supported")
            }
            _ => bail!("axis {i} of {shape} is not of size 1"),
        }
    }
    Ok(a.roles
        .iter()
        .enumerate()
        .filter(|(i, _)| !drop.contains(i))
        .map(|(_, &r)| r)
        .collect())
}

impl Builder {
    /// `Flatten` of the activation, which must keep the batch axis apart.
    pub(super) fn flatten(&mut self, n: &NodeProto, a: &Act, out: &mut Act) -> Result<()> {
        let shape = a.describe();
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
        Ok(())
    }

    /// `Reshape` of the activation to `target` (resolved against its shape): a Flatten, a
    /// Reshape layer, or nothing when the Keras shape does not change.
    pub(super) fn reshape(
        &mut self,
        a: &Act,
        out: &mut Act,
        target: &[IDim],
        allowzero: bool,
    ) -> Result<()> {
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
}
