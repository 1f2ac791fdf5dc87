//! CART on the survey's HSV pixels (linfa-trees, Gini): the training samples, the fit, and the
//! fitted tree turned into the core's nodes and the tree JSON.

use anyhow::{Result, anyhow, bail};
use linfa::prelude::*;
use linfa_trees::{DecisionTree, SplitQuality, TreeNode};
use ndarray::{Array1, Array2};
use serde_json::{Value, json};
use trajguide_core::Tree;
use trajguide_core::tree::{Channel, Node};

use super::scores::Labelled;
use super::{MIN_IMPURITY_DECREASE, SAMPLE_STEP};

/// Default of [`TrainOptions::negatives_per_line`], chosen on varied simulator surveys of all
/// five tape colours (`docs/colour-trees.md`).
pub const DEFAULT_NEGATIVES_PER_LINE: usize = 4;

/// Class-weighted training samples: every [`SAMPLE_STEP`]-th pixel each way of every image, then all
/// line samples and an evenly spaced subset of the others of the same size (linfa-trees 0.8
/// panics on some weighted fits, so the classes are balanced by sampling instead).
pub(super) fn training_samples(
    set: &[Labelled],
    ratio: usize,
) -> Result<(Vec<[u8; 3]>, Vec<bool>)> {
    let (all_line, all_pixels) = set.iter().fold((0, 0), |(l, n), img| {
        (
            l + img.truth.iter().filter(|&&t| t).count(),
            n + img.truth.len(),
        )
    });
    if all_line == 0 || all_line == all_pixels {
        bail!(
            "the training masks mark {all_line} of {all_pixels} pixels as line: a tree needs \
             both line and other pixels"
        );
    }
    let sample = |step: usize| {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for img in set {
            for row in (0..img.height).step_by(step) {
                for col in (0..img.width).step_by(step) {
                    let i = row * img.width + col;
                    x.push(img.hsv[i]);
                    y.push(img.truth[i]);
                }
            }
        }
        (x, y)
    };
    let (mut x, mut y) = sample(SAMPLE_STEP);
    let mut positives = y.iter().filter(|&&l| l).count();
    if positives == 0 || positives == y.len() {
        // So few pixels of one class that the stride missed them all: take every pixel.
        (x, y) = sample(1);
        positives = y.iter().filter(|&&l| l).count();
    }
    let negatives = y.len() - positives;
    let keep_every = (negatives / (positives * ratio.max(1))).max(1);
    let mut seen_negative = 0usize;
    let (mut bx, mut by) = (Vec::new(), Vec::new());
    for (p, &l) in x.iter().zip(&y) {
        let keep = l || {
            seen_negative += 1;
            seen_negative.is_multiple_of(keep_every)
        };
        if keep {
            bx.push(*p);
            by.push(l);
        }
    }
    Ok((bx, by))
}

/// One fitted tree: its core nodes and why it is shallower than asked, if it is.
pub(super) struct Fitted {
    pub(super) nodes: Vec<Node>,
    pub(super) tree: Tree,
    pub(super) shortfall: Option<String>,
}

pub(super) fn fit(name: &str, x: &[[u8; 3]], y: &[bool], depth: usize) -> Result<Fitted> {
    let records = Array2::from_shape_fn((x.len(), 3), |(i, j)| x[i][j] as f64);
    let targets = Array1::from_iter(y.iter().map(|&l| l as usize));
    let data = Dataset::new(records, targets);
    let model = DecisionTree::params()
        .split_quality(SplitQuality::Gini)
        .max_depth(Some(depth))
        .min_impurity_decrease(MIN_IMPURITY_DECREASE)
        .fit(&data)
        .map_err(|e| anyhow!("tree training failed: {e}"))?;
    let nodes = to_nodes(model.root_node())?;
    let tree = Tree::new(name, &nodes).map_err(|e| anyhow!("{e}"))?;
    let shortfall = (tree.depth() < depth).then(|| shortfall(model.root_node(), x, y, depth));
    Ok(Fitted {
        nodes,
        tree,
        shortfall,
    })
}

/// The linfa tree as core nodes, breadth-first; `le` is the floor of the midpoint threshold
/// (training sends `value <= threshold` left, which for integers is `value <= floor`).
pub(super) fn to_nodes(root: &TreeNode<f64, usize>) -> Result<Vec<Node>> {
    let mut nodes: Vec<Option<Node>> = vec![None];
    let mut queue = std::collections::VecDeque::from([(root, 0usize)]);
    while let Some((n, at)) = queue.pop_front() {
        if let Some(label) = n.prediction() {
            nodes[at] = Some(Node::Leaf(label == 1));
            continue;
        }
        let (feature, value, _) = n.split();
        let channel = CHANNELS[feature.min(2)];
        let le = value.floor().clamp(0.0, 255.0) as u8;
        let (left, right) = (nodes.len(), nodes.len() + 1);
        nodes.push(None);
        nodes.push(None);
        if nodes.len() > trajguide_core::tree::MAX_NODES {
            bail!("tree too large; lower --max-depth");
        }
        nodes[at] = Some(Node::Split {
            channel,
            le,
            left: left as u8,
            right: right as u8,
        });
        let children = n.children();
        for (slot, child) in [left, right].into_iter().zip(children) {
            match child {
                Some(c) => queue.push_back((c, slot)),
                None => nodes[slot] = Some(Node::Leaf(false)),
            }
        }
    }
    Ok(nodes
        .into_iter()
        .map(|n| n.unwrap_or(Node::Leaf(false)))
        .collect())
}

pub(super) const CHANNELS: [Channel; 3] = [Channel::H, Channel::S, Channel::V];
pub(super) const CHANNEL_NAMES: [&str; 3] = ["h", "s", "v"];

pub(super) fn class(line: bool) -> &'static str {
    if line { "line" } else { "not line" }
}

/// Why the fitted tree stops short of `asked`: for every leaf above that depth, from the
/// training samples that reach it — pure, no split lowers the Gini impurity, or the splits
/// below it all predicted one class and linfa pruned them away.
pub(super) fn shortfall(
    root: &TreeNode<f64, usize>,
    x: &[[u8; 3]],
    y: &[bool],
    asked: usize,
) -> String {
    let mut reasons = Vec::new();
    let mut reached = 0;
    let all: Vec<usize> = (0..x.len()).collect();
    let mut stack = vec![(root, all, String::new(), 0usize)];
    while let Some((n, idx, path, depth)) = stack.pop() {
        match n.prediction() {
            None => {
                let (f, v, _) = n.split();
                let (le, gt): (Vec<usize>, Vec<usize>) =
                    idx.iter().partition(|&&i| f64::from(x[i][f]) <= v);
                let c = CHANNEL_NAMES[f.min(2)];
                let le_floor = v.floor();
                let join = |cond: String| {
                    if path.is_empty() {
                        cond
                    } else {
                        format!("{path}, {cond}")
                    }
                };
                let children = n.children();
                if let Some(Some(r)) = children.get(1) {
                    stack.push((r, gt, join(format!("{c} > {le_floor}")), depth + 1));
                }
                if let Some(Some(l)) = children.first() {
                    stack.push((l, le, join(format!("{c} <= {le_floor}")), depth + 1));
                }
            }
            Some(label) => {
                reached = reached.max(depth);
                if depth >= asked {
                    continue;
                }
                let line = idx.iter().filter(|&&i| y[i]).count();
                let other = idx.len() - line;
                let at = if path.is_empty() {
                    "root".to_string()
                } else {
                    path
                };
                let why = if line == 0 || other == 0 {
                    format!("pure ({} samples, all {})", idx.len(), class(line > 0))
                } else if best_gini_decrease(x, y, &idx) < MIN_IMPURITY_DECREASE {
                    format!(
                        "no split lowers its Gini impurity ({line} line, {other} not line \
                         samples)"
                    )
                } else {
                    format!(
                        "every split below it down to depth {asked} predicted {} on both \
                         sides, so they were pruned ({line} line, {other} not line samples)",
                        class(label == 1)
                    )
                };
                reasons.push(format!("{at}: {why}"));
            }
        }
    }
    format!("depth {reached} of {asked}: {}", reasons.join("; "))
}

/// The largest Gini impurity decrease of one split `channel <= t` over the samples `idx`.
pub(super) fn best_gini_decrease(x: &[[u8; 3]], y: &[bool], idx: &[usize]) -> f64 {
    let gini = |line: f64, n: f64| {
        if n == 0.0 {
            0.0
        } else {
            let p = line / n;
            1.0 - p * p - (1.0 - p) * (1.0 - p)
        }
    };
    let n = idx.len() as f64;
    let line_all = idx.iter().filter(|&&i| y[i]).count() as f64;
    let parent = gini(line_all, n);
    let mut best = 0.0f64;
    for c in 0..3 {
        let mut count = [0usize; 256];
        let mut line = [0usize; 256];
        for &i in idx {
            count[x[i][c] as usize] += 1;
            line[x[i][c] as usize] += usize::from(y[i]);
        }
        let (mut ln, mut ll) = (0usize, 0usize);
        for v in 0..255 {
            ln += count[v];
            ll += line[v];
            if ln == 0 || ln == idx.len() {
                continue;
            }
            let (ln, ll) = (ln as f64, ll as f64);
            let split = ln / n * gini(ll, ln) + (n - ln) / n * gini(line_all - ll, n - ln);
            best = best.max(parent - split);
        }
    }
    best
}

pub(super) fn node_json(n: &Node) -> Value {
    match *n {
        Node::Leaf(line) => json!({"line": line}),
        Node::Split {
            channel,
            le,
            left,
            right,
        } => json!({
            "channel": CHANNEL_NAMES[channel.index()],
            "le": le,
            "left": left,
            "right": right
        }),
    }
}
