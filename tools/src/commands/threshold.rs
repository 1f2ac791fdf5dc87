//! `trajguide threshold train`: learn a colour tree (CART, Gini) from survey images and masks.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use linfa::prelude::*;
use linfa_trees::{DecisionTree, SplitQuality, TreeNode};
use ndarray::{Array1, Array2};
use serde_json::{Value, json};
use trajguide_core::preprocess::{Blur, Config};
use trajguide_core::tree::{Channel, Node};
use trajguide_core::{Tree, TreeSet};
use trajguide_hal_linux::files;

use crate::stages;

/// Options of `trajguide threshold train`.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Survey images.
    pub images: PathBuf,
    /// Masks: `<stem>_mask.png` or `<stem>.png`, white = line.
    pub masks: PathBuf,
    /// Tree depth (the paper: 2).
    pub max_depth: usize,
    /// Colour name.
    pub name: String,
    /// Blur used by the robot.
    pub blur: Blur,
    /// Add to (or replace in) this tree set file instead of writing a single tree.
    pub append: Option<PathBuf>,
    /// Output JSON.
    pub output: PathBuf,
}

/// Blurred HSV pixels of an image and their labels, every `step`-th pixel in each direction.
fn samples(
    image: &Path,
    mask: &Path,
    blur: Blur,
    step: usize,
) -> Result<(Vec<[u8; 3]>, Vec<bool>)> {
    let img = files::load(image, None)?;
    let m = files::load(mask, None)?;
    if (img.width, img.height) != (m.width, m.height) {
        bail!(
            "{}: mask is {}x{}, image {}x{}",
            mask.display(),
            m.width,
            m.height,
            img.width,
            img.height
        );
    }
    let frame = img
        .frame()
        .map_err(|e| anyhow::anyhow!("{}: {e}", image.display()))?;
    let cfg = Config::new().with_blur(blur);
    let hsv = stages::to_hsv(&stages::gaussian_blur(&stages::to_rgb(&frame, &cfg), blur));
    let mask_rgb = m.to_rgb();
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for row in (0..img.height).step_by(step) {
        for col in (0..img.width).step_by(step) {
            let i = row * img.width + col;
            x.push([hsv.data[3 * i], hsv.data[3 * i + 1], hsv.data[3 * i + 2]]);
            y.push(mask_rgb[3 * i] > 127);
        }
    }
    Ok((x, y))
}

fn mask_for(masks: &Path, image: &Path) -> Result<PathBuf> {
    let stem = image.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    for candidate in [format!("{stem}_mask.png"), format!("{stem}.png")] {
        let p = masks.join(&candidate);
        if p.is_file() && p != image {
            return Ok(p);
        }
    }
    bail!(
        "{}: no mask {stem}_mask.png or {stem}.png in {}",
        image.display(),
        masks.display()
    )
}

/// The linfa tree as core nodes, breadth-first; `le` is the floor of the midpoint threshold
/// (training sends `value <= threshold` left, which for integers is `value <= floor`).
fn to_nodes(root: &TreeNode<f64, usize>) -> Result<Vec<Node>> {
    let mut nodes: Vec<Option<Node>> = vec![None];
    let mut queue = std::collections::VecDeque::from([(root, 0usize)]);
    while let Some((n, at)) = queue.pop_front() {
        if let Some(label) = n.prediction() {
            nodes[at] = Some(Node::Leaf(label == 1));
            continue;
        }
        let (feature, value, _) = n.split();
        let channel = [Channel::H, Channel::S, Channel::V][feature.min(2)];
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

fn node_json(n: &Node) -> Value {
    match *n {
        Node::Leaf(line) => json!({"line": line}),
        Node::Split {
            channel,
            le,
            left,
            right,
        } => {
            let c = match channel {
                Channel::H => "h",
                Channel::S => "s",
                Channel::V => "v",
            };
            json!({"channel": c, "le": le, "left": left, "right": right})
        }
    }
}

fn accuracy(tree: &Tree, x: &[[u8; 3]], y: &[bool]) -> f64 {
    let ok = x
        .iter()
        .zip(y)
        .filter(|&(p, l)| tree.classify(*p) == *l)
        .count();
    ok as f64 / x.len().max(1) as f64
}

/// Runs the command.
pub fn train(o: &TrainOptions) -> Result<String> {
    let images: Vec<PathBuf> = files::list(&o.images)?
        .into_iter()
        .filter(|p| {
            !p.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("")
                .ends_with("_mask")
        })
        .collect();
    if images.is_empty() {
        bail!("{}: no images", o.images.display());
    }
    let held = (images.len() / 5).max(usize::from(images.len() > 1));
    let (train_imgs, test_imgs) = images.split_at(images.len() - held);
    let step = 4;
    let collect = |set: &[PathBuf]| -> Result<(Vec<[u8; 3]>, Vec<bool>)> {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for p in set {
            let (a, b) = samples(p, &mask_for(&o.masks, p)?, o.blur, step)?;
            x.extend(a);
            y.extend(b);
        }
        Ok((x, y))
    };
    let (xtr, ytr) = collect(train_imgs)?;
    let (xte, yte) = collect(test_imgs)?;
    let positives = ytr.iter().filter(|&&l| l).count();
    if positives == 0 || positives == ytr.len() {
        bail!(
            "the masks mark {} of {} sampled pixels as line: need both classes",
            positives,
            ytr.len()
        );
    }
    // Balanced classes: keep every line pixel and an evenly spaced subset of the others of the
    // same size (linfa-trees 0.8 panics on some weighted fits, so balance by sampling instead).
    let negatives = ytr.len() - positives;
    let keep_every = (negatives / positives).max(1);
    let mut seen_negative = 0usize;
    let (mut bx, mut by) = (Vec::new(), Vec::new());
    for (p, &l) in xtr.iter().zip(&ytr) {
        let keep = l || {
            seen_negative += 1;
            seen_negative.is_multiple_of(keep_every)
        };
        if keep {
            bx.push(*p);
            by.push(l);
        }
    }
    let records = Array2::from_shape_fn((bx.len(), 3), |(i, j)| bx[i][j] as f64);
    let targets = Array1::from_iter(by.iter().map(|&l| l as usize));
    let data = Dataset::new(records, targets);
    let model = DecisionTree::params()
        .split_quality(SplitQuality::Gini)
        .max_depth(Some(o.max_depth))
        .fit(&data)
        .map_err(|e| anyhow::anyhow!("tree training failed: {e}"))?;
    let nodes = to_nodes(model.root_node())?;
    let tree = Tree::new(&o.name, &nodes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let tree_json =
        json!({"name": o.name, "nodes": nodes.iter().map(node_json).collect::<Vec<_>>()});
    let doc = match &o.append {
        None => tree_json,
        Some(p) => {
            let mut colors: Vec<Value> = if p.is_file() {
                let v: Value = serde_json::from_str(&std::fs::read_to_string(p)?)
                    .with_context(|| format!("{}: not JSON", p.display()))?;
                v.get("colors")
                    .and_then(|c| c.as_array())
                    .cloned()
                    .unwrap_or_else(|| vec![v])
            } else {
                vec![]
            };
            colors.retain(|c| c["name"] != o.name);
            colors.push(tree_json);
            json!({"colors": colors})
        }
    };
    let text = serde_json::to_string_pretty(&doc)?;
    TreeSet::from_json(text.as_bytes())
        .map_err(|e| anyhow::anyhow!("internal: written trees do not parse: {e}"))?;
    crate::atomic::write(&o.output, text.as_bytes())?;
    let mut s = String::new();
    writeln!(
        s,
        "tree \"{}\" (depth {}, {} nodes):",
        o.name,
        tree.depth(),
        nodes.len()
    )?;
    for (i, n) in nodes.iter().enumerate() {
        writeln!(s, "  {i}: {n:?}")?;
    }
    writeln!(
        s,
        "pixel accuracy: train {:.2} % ({} images, {} pixels), held-out {:.2} % ({} images)",
        100.0 * accuracy(&tree, &xtr, &ytr),
        train_imgs.len(),
        xtr.len(),
        100.0 * accuracy(&tree, &xte, &yte),
        test_imgs.len()
    )?;
    writeln!(s, "wrote {}", o.output.display())?;
    Ok(s)
}
