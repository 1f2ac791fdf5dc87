//! Shape arithmetic shared by constant folding and the activation: axes, permutations,
//! unsqueezes, and transposing, broadcasting, concatenating and reshaping row-major tensors.

use anyhow::{Context, Result, anyhow, bail};

use super::value::{IDim, count};
use super::{MAX_FOLDED, MAX_RANK};

/// Normalises a possibly negative axis of a tensor of `rank`.
pub(super) fn axis(a: i64, rank: usize) -> Result<usize> {
    let r = i64::try_from(rank)?;
    if a < -r || a >= r {
        bail!("axis {a} is out of range for rank {rank}");
    }
    Ok(usize::try_from(if a < 0 { a + r } else { a })?)
}

/// `perm` (default: reversed) validated as a permutation of `0..rank`.
pub(super) fn permutation(perm: Option<&[i64]>, rank: usize) -> Result<Vec<usize>> {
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
pub(super) fn unsqueeze_positions(axes: &[i64], rank: usize) -> Result<Vec<usize>> {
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
pub(super) fn insert_at<T: Copy>(items: &[T], positions: &[usize], fill: T) -> Vec<T> {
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
pub(super) fn shape_range(len: usize, start: Option<i64>, end: Option<i64>) -> (usize, usize) {
    let l = len as i64;
    let clamp = |v: i64| {
        let v = if v < 0 { v.saturating_add(l) } else { v };
        v.clamp(0, l) as usize
    };
    let (s, e) = (clamp(start.unwrap_or(0)), clamp(end.unwrap_or(l)));
    (s, e.max(s))
}

pub(super) fn transpose<T: Copy>(
    dims: &[usize],
    data: &[T],
    perm: &[usize],
) -> Result<(Vec<usize>, Vec<T>)> {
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

pub(super) fn broadcast<A: Copy, B: Copy, C>(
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

pub(super) fn concat<T: Copy>(parts: &[(&[usize], &[T])], ax: i64) -> Result<(Vec<usize>, Vec<T>)> {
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
pub(super) fn reshape_dims(dims: &[usize], target: &[IDim], allowzero: bool) -> Result<Vec<usize>> {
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
