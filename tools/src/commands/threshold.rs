//! `trajguide threshold train`: learn a colour tree (CART, Gini) from survey images and masks.
//!
//! Every image goes through the robot's own stages first: the region of interest is cut out and
//! treated as the whole image, then blurred and converted to HSV exactly as on the robot, so the
//! tree learns the colours it will see. Pixels outside the region are neither trained on nor
//! scored.
//!
//! The images are split, whole, into a training and a held-out set: a seeded random choice of
//! `holdout_fraction` of them (at least one), or a separate survey directory. Each set is scored
//! on *all* its pixels (training samples every 4th pixel each way, then balances the classes)
//! and through the robot's full pipeline: the 32x32 grid `trajguide_core::Preprocessor` makes
//! from the frame with the learned tree, against the grid of the true mask after the same area
//! resize and binarisation.
//!
//! A mask without line pixels is a legitimate negative (a frame with no tape in view) and is
//! used like any other; only a training set whose masks, all together, have no line pixels or
//! nothing but line pixels is refused, since no tree can be learned from one class.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use linfa::prelude::*;
use linfa_trees::{DecisionTree, SplitQuality, TreeNode};
use ndarray::{Array1, Array2};
use serde_json::{Value, json};
use trajguide_core::preprocess::{Blur, Config, Grid, Roi};
use trajguide_core::tree::{Channel, Node};
use trajguide_core::{Preprocessor, Tree, TreeSet};
use trajguide_hal_linux::files::{self, OwnedFrame};

use crate::{data, stages};

/// Deepest tree `--max-depth` accepts: depth 4 is at most 31 nodes, well inside the core's 63.
pub const MAX_DEPTH: usize = 4;
/// `--max-depth auto` picks the shallowest depth whose held-out IoU is within this of the best.
pub const AUTO_TOLERANCE: f64 = 0.005;
/// Grid side of the agreement score (the robot's 32x32 grid).
pub const GRID: usize = 32;
/// Training samples every `SAMPLE_STEP`-th pixel in each direction (scores use all pixels).
const SAMPLE_STEP: usize = 4;
/// linfa-trees' default: a split must lower the Gini impurity by at least this.
const MIN_IMPURITY_DECREASE: f64 = 0.00001;

/// How deep the tree may grow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Depth {
    /// At most this many splits from root to leaf, 1..=[`MAX_DEPTH`].
    Fixed(usize),
    /// Fit depths 1..=[`MAX_DEPTH`] and keep the shallowest whose held-out IoU is within
    /// [`AUTO_TOLERANCE`] of the best.
    Auto,
}

impl std::fmt::Display for Depth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Depth::Fixed(d) => write!(f, "{d}"),
            Depth::Auto => f.write_str("auto"),
        }
    }
}

/// Parses `--max-depth`: `1` to `4`, or `auto`.
pub fn parse_depth(s: &str) -> Result<Depth> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(Depth::Auto);
    }
    match s.trim().parse::<usize>() {
        Ok(d) if (1..=MAX_DEPTH).contains(&d) => Ok(Depth::Fixed(d)),
        _ => bail!(
            "--max-depth `{s}` is not 1 to {MAX_DEPTH} or auto (a colour tree has at most {} nodes)",
            trajguide_core::tree::MAX_NODES
        ),
    }
}

/// How many non-line training samples to keep per line sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Negatives {
    /// This many, 1..=100 (1 = balanced classes).
    Fixed(usize),
    /// Try each of [`AUTO_NEGATIVES`] and keep the tree with the best held-out IoU.
    Auto,
}

/// What `--negatives-per-line auto` tries.
pub const AUTO_NEGATIVES: [usize; 4] = [1, 2, 4, 8];

impl std::fmt::Display for Negatives {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Negatives::Fixed(n) => write!(f, "{n}"),
            Negatives::Auto => f.write_str("auto"),
        }
    }
}

/// Parses `--negatives-per-line`: `1` to `100`, or `auto`.
pub fn parse_negatives(s: &str) -> Result<Negatives> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(Negatives::Auto);
    }
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=100).contains(&n) => Ok(Negatives::Fixed(n)),
        _ => bail!("--negatives-per-line `{s}` is not 1 to 100 or auto"),
    }
}

/// Where the held-out images come from.
#[derive(Clone, Debug, PartialEq)]
pub enum Holdout {
    /// A seeded random choice of this fraction (0 < f < 1) of the images, at least one.
    Random {
        /// Share of the images held out.
        fraction: f64,
        /// Seed of the choice.
        seed: u64,
    },
    /// A separate survey: images and their masks in this directory; all of `images` trains.
    Dir(PathBuf),
}

/// Options of `trajguide threshold train`.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Survey images.
    pub images: PathBuf,
    /// Masks: `<stem>_mask.png` or `<stem>.png`, white = line (mean of the channels above 127).
    pub masks: PathBuf,
    /// The held-out images.
    pub holdout: Holdout,
    /// Tree depth (the paper: 2).
    pub max_depth: Depth,
    /// Colour name.
    pub name: String,
    /// Blur used by the robot.
    pub blur: Blur,
    /// Binarisation threshold used by the robot (a grid cell is 1 above it).
    pub binarize: u8,
    /// Region of interest used by the robot; `None` is the whole image.
    pub roi: Option<Roi>,
    /// Add to (or replace in) this tree set file instead of writing a single tree.
    pub append: Option<PathBuf>,
    /// Output JSON.
    pub output: PathBuf,
    /// Non-line training samples kept per line sample (1 = balanced classes). More favours
    /// precision over recall: a balanced tree calls "line" whatever is at least as likely line
    /// as not under equal priors, which on a floor where the tape is 5 % of the pixels turns
    /// similar hues into line.
    pub negatives_per_line: Negatives,
}

impl TrainOptions {
    /// The defaults for `images` and `masks`: depth 2, 20 % held out with seed 0, blur 5,
    /// threshold 127, no region of interest.
    pub fn new(images: PathBuf, masks: PathBuf, name: &str, output: PathBuf) -> TrainOptions {
        TrainOptions {
            images,
            masks,
            holdout: Holdout::Random {
                fraction: 0.2,
                seed: 0,
            },
            max_depth: Depth::Fixed(2),
            name: name.into(),
            blur: Blur::K5,
            binarize: 127,
            roi: None,
            append: None,
            output,
            negatives_per_line: Negatives::Fixed(DEFAULT_NEGATIVES_PER_LINE),
        }
    }

    fn config(&self) -> Config {
        Config::new()
            .with_blur(self.blur)
            .with_threshold(self.binarize)
            .with_grid(GRID, GRID)
            .with_roi(self.roi)
    }
}

/// One survey image cut to the region of interest: the frame, and per region pixel its blurred
/// HSV colour and its label.
struct Labelled {
    path: PathBuf,
    frame: OwnedFrame,
    width: usize,
    height: usize,
    hsv: Vec<[u8; 3]>,
    truth: Vec<bool>,
}

impl Labelled {
    fn load(image: &Path, mask_dir: &Path, config: &Config) -> Result<Labelled> {
        let mask_path = mask_for(mask_dir, image)?;
        let frame = files::load(image, None)?;
        let mask = files::load(&mask_path, None)?;
        if (frame.width, frame.height) != (mask.width, mask.height) {
            bail!(
                "{}: mask is {}x{}, but its image {} is {}x{}",
                mask_path.display(),
                mask.width,
                mask.height,
                image.display(),
                frame.width,
                frame.height
            );
        }
        let roi = config.roi.unwrap_or(Roi {
            x: 0,
            y: 0,
            width: frame.width,
            height: frame.height,
        });
        let inside = roi.width > 0
            && roi.height > 0
            && roi
                .x
                .checked_add(roi.width)
                .is_some_and(|e| e <= frame.width)
            && roi
                .y
                .checked_add(roi.height)
                .is_some_and(|e| e <= frame.height);
        if !inside {
            bail!(
                "{}: region {}x{} at ({}, {}) is empty or outside the {}x{} image",
                image.display(),
                roi.width,
                roi.height,
                roi.x,
                roi.y,
                frame.width,
                frame.height
            );
        }
        let k = config.blur.size();
        if roi.width < k || roi.height < k {
            bail!(
                "{}: a {}x{} image is smaller than the {k}x{k} blur",
                image.display(),
                roi.width,
                roi.height
            );
        }
        if roi.width < GRID || roi.height < GRID {
            bail!(
                "{}: a {}x{} image is smaller than the {GRID}x{GRID} grid",
                image.display(),
                roi.width,
                roi.height
            );
        }
        let view = frame
            .frame()
            .map_err(|e| anyhow!("{}: {e}", image.display()))?;
        let hsv = stages::to_hsv(&stages::gaussian_blur(
            &stages::to_rgb(&view, config),
            config.blur,
        ));
        let mask_rgb = mask.to_rgb();
        let mut truth = Vec::with_capacity(roi.width * roi.height);
        for y in roi.y..roi.y + roi.height {
            for x in roi.x..roi.x + roi.width {
                let p = &mask_rgb[3 * (y * mask.width + x)..][..3];
                truth.push(p.iter().map(|&c| u32::from(c)).sum::<u32>() > 3 * 127);
            }
        }
        Ok(Labelled {
            path: image.to_path_buf(),
            width: roi.width,
            height: roi.height,
            hsv: hsv
                .data
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect(),
            truth,
            frame,
        })
    }

    /// The true mask's grid: area resize of the 0 / 255 mask, then `> threshold`.
    fn true_grid(&self, threshold: u8) -> Grid {
        let mask = stages::Image {
            width: self.width,
            height: self.height,
            channels: 1,
            data: self
                .truth
                .iter()
                .map(|&t| if t { 255 } else { 0 })
                .collect(),
        };
        let small = stages::resize_area(&mask, GRID, GRID);
        let mut grid = Grid::new(GRID, GRID);
        for (i, &v) in small.data.iter().enumerate() {
            grid.set_bit(i, v > threshold);
        }
        grid
    }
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

/// The survey images of `dir` (frame files whose stem does not end in `_mask`), sorted.
fn survey_images(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        bail!("{}: not a directory of survey images", dir.display());
    }
    let images: Vec<PathBuf> = files::list(dir)?
        .into_iter()
        .filter(|p| {
            !p.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("")
                .ends_with("_mask")
        })
        .collect();
    if images.is_empty() {
        bail!(
            "{}: no survey images (.png, .jpg, .yuyv, .rgb, .bgr besides *_mask files)",
            dir.display()
        );
    }
    Ok(images)
}

/// Pixel and grid counts of one set of images scored with one tree.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Scores {
    /// Images scored.
    pub images: usize,
    /// Line pixels called line.
    pub true_pos: usize,
    /// Other pixels called line.
    pub false_pos: usize,
    /// Line pixels missed.
    pub false_neg: usize,
    /// Other pixels called other.
    pub true_neg: usize,
    /// Grid cells compared (1024 per image).
    pub cells: usize,
    /// Cells where the robot's grid equals the true mask's grid.
    pub cells_equal: usize,
    /// Line cells of the true mask's grid (a grid of nothing but 0 agrees on the others).
    pub cells_line: usize,
}

impl Scores {
    /// Pixels scored.
    pub fn pixels(&self) -> usize {
        self.true_pos + self.false_pos + self.false_neg + self.true_neg
    }

    /// Share of pixels classified as the masks say.
    pub fn accuracy(&self) -> f64 {
        ratio(self.true_pos + self.true_neg, self.pixels()).unwrap_or(1.0)
    }

    /// Share of pixels called line that are line; `None` when none was called line.
    pub fn precision(&self) -> Option<f64> {
        ratio(self.true_pos, self.true_pos + self.false_pos)
    }

    /// Share of line pixels called line; `None` when the masks have no line pixels.
    pub fn recall(&self) -> Option<f64> {
        ratio(self.true_pos, self.true_pos + self.false_neg)
    }

    /// Intersection over union of the line pixels; 1 when there is no line and none was found.
    pub fn iou(&self) -> f64 {
        ratio(
            self.true_pos,
            self.true_pos + self.false_pos + self.false_neg,
        )
        .unwrap_or(1.0)
    }

    /// Share of 32x32 cells where the robot's grid equals the true mask's grid.
    pub fn grid_agreement(&self) -> f64 {
        ratio(self.cells_equal, self.cells).unwrap_or(1.0)
    }

    fn json(&self, images: &[PathBuf]) -> Value {
        json!({
            "images": images.iter().map(|p| file_name(p)).collect::<Vec<_>>(),
            "pixels": self.pixels(),
            "accuracy": round4(self.accuracy()),
            "precision": self.precision().map(round4),
            "recall": self.recall().map(round4),
            "iou": round4(self.iou()),
            "grid_agreement": round4(self.grid_agreement()),
        })
    }
}

fn ratio(a: usize, b: usize) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Pixel counts only (no grids): what `--max-depth auto` compares.
fn pixel_scores(tree: &Tree, set: &[Labelled]) -> Scores {
    let mut s = Scores {
        images: set.len(),
        ..Scores::default()
    };
    for img in set {
        for (&p, &t) in img.hsv.iter().zip(&img.truth) {
            match (tree.classify(p), t) {
                (true, true) => s.true_pos += 1,
                (true, false) => s.false_pos += 1,
                (false, true) => s.false_neg += 1,
                (false, false) => s.true_neg += 1,
            }
        }
    }
    s
}

/// Pixel counts and the grid agreement through the core's streaming pipeline.
fn scores(tree: &Tree, set: &[Labelled], config: &Config) -> Result<Scores> {
    let mut s = pixel_scores(tree, set);
    let mut pre: Box<Preprocessor<{ crate::commands::preprocess::MAX_WIDTH }, 1>> = Box::default();
    for img in set {
        let view = img
            .frame
            .frame()
            .map_err(|e| anyhow!("{}: {e}", img.path.display()))?;
        let processed = pre
            .process(&view, std::slice::from_ref(tree), config)
            .map_err(|e| anyhow!("{}: {e}", img.path.display()))?;
        let robot = *processed.grid(0).context("one tree gives one grid")?;
        let truth = img.true_grid(config.threshold);
        s.cells += robot.len();
        s.cells_equal += robot
            .iter()
            .zip(truth.iter())
            .filter(|(a, b)| a == b)
            .count();
        s.cells_line += truth.count_ones() as usize;
    }
    Ok(s)
}

/// Default of [`TrainOptions::negatives_per_line`], chosen on varied simulator surveys of all
/// five tape colours (`docs/colour-trees.md`).
pub const DEFAULT_NEGATIVES_PER_LINE: usize = 4;

/// Class-weighted training samples: every [`SAMPLE_STEP`]-th pixel each way of every image, then all
/// line samples and an evenly spaced subset of the others of the same size (linfa-trees 0.8
/// panics on some weighted fits, so the classes are balanced by sampling instead).
fn training_samples(set: &[Labelled], ratio: usize) -> Result<(Vec<[u8; 3]>, Vec<bool>)> {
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
struct Fitted {
    nodes: Vec<Node>,
    tree: Tree,
    shortfall: Option<String>,
}

fn fit(name: &str, x: &[[u8; 3]], y: &[bool], depth: usize) -> Result<Fitted> {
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
fn to_nodes(root: &TreeNode<f64, usize>) -> Result<Vec<Node>> {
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

const CHANNELS: [Channel; 3] = [Channel::H, Channel::S, Channel::V];
const CHANNEL_NAMES: [&str; 3] = ["h", "s", "v"];

fn class(line: bool) -> &'static str {
    if line { "line" } else { "not line" }
}

/// Why the fitted tree stops short of `asked`: for every leaf above that depth, from the
/// training samples that reach it — pure, no split lowers the Gini impurity, or the splits
/// below it all predicted one class and linfa pruned them away.
fn shortfall(root: &TreeNode<f64, usize>, x: &[[u8; 3]], y: &[bool], asked: usize) -> String {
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
fn best_gini_decrease(x: &[[u8; 3]], y: &[bool], idx: &[usize]) -> f64 {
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

fn node_json(n: &Node) -> Value {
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

/// The held-out IoU of one setting tried by `--max-depth auto` or `--negatives-per-line auto`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthTrial {
    /// Non-line samples per line sample.
    pub negatives: usize,
    /// Depth asked for.
    pub asked: usize,
    /// Depth the fitted tree reached.
    pub reached: usize,
    /// Held-out IoU of line pixels.
    pub held_out_iou: f64,
}

/// A learned tree and how well it does.
#[derive(Clone, Debug)]
pub struct Learned {
    /// The tree.
    pub tree: Tree,
    /// Its nodes (as written to the JSON).
    pub nodes: Vec<Node>,
    /// Depth asked for (with `auto`, the depth chosen).
    pub asked: usize,
    /// Non-line samples per line sample (with `auto`, the ratio chosen).
    pub negatives: usize,
    /// Why the tree is shallower than asked, when it is.
    pub shortfall: Option<String>,
    /// Training images, sorted.
    pub train_images: Vec<PathBuf>,
    /// Held-out images, sorted.
    pub held_out_images: Vec<PathBuf>,
    /// Scores on the training images.
    pub train: Scores,
    /// Scores on the held-out images.
    pub held_out: Scores,
    /// With `auto` depth or ratio: every setting tried.
    pub trials: Vec<DepthTrial>,
}

/// Checks that `output` may be written: not one of the input files, and a regular file if it
/// exists.
fn check_output(output: &Path, inputs: &[PathBuf]) -> Result<()> {
    for p in inputs {
        crate::paths::input(p);
    }
    crate::paths::output(output)
}

/// Learns the tree and scores it; writes nothing.
pub fn learn(o: &TrainOptions) -> Result<Learned> {
    let config = o.config();
    let images = survey_images(&o.images)?;
    let (train_paths, held_paths, held_masks) = match &o.holdout {
        Holdout::Random { fraction, seed } => {
            if !(*fraction > 0.0 && *fraction < 1.0) {
                bail!("--holdout-fraction {fraction} is not between 0 and 1");
            }
            if images.len() < 2 {
                bail!(
                    "{}: one image cannot be split into training and held-out images (add \
                     images or give --holdout DIR)",
                    o.images.display()
                );
            }
            let held =
                ((images.len() as f64 * fraction).round() as usize).clamp(1, images.len() - 1);
            let mut order: Vec<usize> = (0..images.len()).collect();
            data::shuffle(&mut order, *seed);
            let mut is_held = vec![false; images.len()];
            for &i in &order[..held] {
                is_held[i] = true;
            }
            let (h, t): (Vec<_>, Vec<_>) =
                images.iter().cloned().zip(&is_held).partition(|(_, h)| **h);
            (
                t.into_iter().map(|(p, _)| p).collect::<Vec<_>>(),
                h.into_iter().map(|(p, _)| p).collect::<Vec<_>>(),
                o.masks.clone(),
            )
        }
        Holdout::Dir(dir) => (images.clone(), survey_images(dir)?, dir.clone()),
    };
    let load = |paths: &[PathBuf], masks: &Path| -> Result<Vec<Labelled>> {
        paths
            .iter()
            .map(|p| Labelled::load(p, masks, &config))
            .collect()
    };
    let mut inputs: Vec<PathBuf> = train_paths.iter().chain(&held_paths).cloned().collect();
    for p in &train_paths {
        inputs.push(mask_for(&o.masks, p)?);
    }
    for p in &held_paths {
        inputs.push(mask_for(&held_masks, p)?);
    }
    check_output(&o.output, &inputs)?;
    let train_set = load(&train_paths, &o.masks)?;
    let held_set = load(&held_paths, &held_masks)?;
    let ratios = match o.negatives_per_line {
        Negatives::Fixed(n) => vec![n],
        Negatives::Auto => AUTO_NEGATIVES.to_vec(),
    };
    let mut trials = Vec::new();
    let mut best: Option<(Fitted, usize, usize, f64)> = None;
    for &n in &ratios {
        let (x, y) = training_samples(&train_set, n)?;
        let (fitted, asked) = match o.max_depth {
            Depth::Fixed(d) => {
                let f = fit(&o.name, &x, &y, d)?;
                if ratios.len() > 1 {
                    trials.push(DepthTrial {
                        negatives: n,
                        asked: d,
                        reached: f.tree.depth(),
                        held_out_iou: pixel_scores(&f.tree, &held_set).iou(),
                    });
                }
                (f, d)
            }
            Depth::Auto => {
                let mut fits = Vec::new();
                let first = trials.len();
                for d in 1..=MAX_DEPTH {
                    let f = fit(&o.name, &x, &y, d)?;
                    trials.push(DepthTrial {
                        negatives: n,
                        asked: d,
                        reached: f.tree.depth(),
                        held_out_iou: pixel_scores(&f.tree, &held_set).iou(),
                    });
                    fits.push(f);
                }
                let these = &trials[first..];
                let top = these.iter().map(|t| t.held_out_iou).fold(0.0, f64::max);
                let pick = these
                    .iter()
                    .position(|t| t.held_out_iou >= top - AUTO_TOLERANCE)
                    .unwrap_or(0);
                (fits.swap_remove(pick), pick + 1)
            }
        };
        let iou = pixel_scores(&fitted.tree, &held_set).iou();
        if best.as_ref().is_none_or(|b| iou > b.3) {
            best = Some((fitted, asked, n, iou));
        }
    }
    let (chosen, asked, negatives, _) = best.context("at least one ratio is tried")?;
    Ok(Learned {
        train: scores(&chosen.tree, &train_set, &config)?,
        held_out: scores(&chosen.tree, &held_set, &config)?,
        tree: chosen.tree,
        nodes: chosen.nodes,
        asked,
        negatives,
        shortfall: chosen.shortfall,
        train_images: train_paths,
        held_out_images: held_paths,
        trials,
    })
}

fn percent(x: Option<f64>) -> String {
    x.map_or_else(|| "n/a".into(), |v| format!("{:.2} %", 100.0 * v))
}

/// Runs the command: learns, writes the tree JSON (with a `training` record of the settings and
/// scores, which the core's parser skips) and returns the report.
pub fn train(o: &TrainOptions) -> Result<String> {
    Ok(train_scored(o)?.1)
}

/// [`train`], also returning what was learned and its scores.
pub fn train_scored(o: &TrainOptions) -> Result<(Learned, String)> {
    let l = learn(o)?;
    let config = o.config();
    let mut training = json!({
        "max_depth": o.max_depth.to_string(),
        "depth": l.tree.depth(),
        "negatives_per_line": o.negatives_per_line.to_string(),
        "negatives": l.negatives,
        "blur": o.blur.size(),
        "binarize": o.binarize,
        "grid": [GRID, GRID],
        "roi": o.roi.map(|r| [r.x, r.y, r.width, r.height]),
        "train": l.train.json(&l.train_images),
        "held_out": l.held_out.json(&l.held_out_images),
    });
    match &o.holdout {
        Holdout::Random { fraction, seed } => {
            training["holdout_fraction"] = json!(fraction);
            training["seed"] = json!(seed);
        }
        Holdout::Dir(d) => training["holdout_dir"] = json!(d.display().to_string()),
    }
    if !l.trials.is_empty() {
        training["auto"] = l
            .trials
            .iter()
            .map(|t| json!({"negatives": t.negatives, "depth": t.asked, "reached": t.reached, "held_out_iou": round4(t.held_out_iou)}))
            .collect();
    }
    let tree_json = json!({
        "name": o.name,
        "nodes": l.nodes.iter().map(node_json).collect::<Vec<_>>(),
        "training": training,
    });
    let doc = match &o.append {
        None => tree_json,
        Some(p) => {
            let mut colors: Vec<Value> = if p.is_file() {
                // Not an input in the sense of `paths`: `--append` and `--output` may be one
                // file, the set updated in place (atomically).
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("cannot read {}", p.display()))?;
                let v: Value = serde_json::from_str(&text)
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
        .map_err(|e| anyhow!("internal: written trees do not parse: {e}"))?;
    crate::atomic::write(&o.output, text.as_bytes())?;

    let mut s = String::new();
    if !l.trials.is_empty() {
        if o.max_depth == Depth::Auto {
            writeln!(
                s,
                "--max-depth auto: the shallowest depth within {:.1} IoU points of the best \
                 held-out IoU",
                100.0 * AUTO_TOLERANCE
            )?;
        }
        if o.negatives_per_line == Negatives::Auto {
            writeln!(
                s,
                "--negatives-per-line auto: the ratio whose tree has the best held-out IoU"
            )?;
        }
        writeln!(s, "  negatives  depth  reached  held-out IoU")?;
        for t in &l.trials {
            let mark = if (t.asked, t.negatives) == (l.asked, l.negatives) {
                "  <- chosen"
            } else {
                ""
            };
            writeln!(
                s,
                "  {:>9}  {:>5}  {:>7}  {:>10.2} %{mark}",
                t.negatives,
                t.asked,
                t.reached,
                100.0 * t.held_out_iou
            )?;
        }
    }
    writeln!(
        s,
        "tree \"{}\" (depth {} of {}, {} nodes, {} non-line samples per line sample):",
        o.name,
        l.tree.depth(),
        l.asked,
        l.nodes.len(),
        l.negatives
    )?;
    for (i, n) in l.nodes.iter().enumerate() {
        writeln!(s, "  {i}: {n:?}")?;
    }
    if let Some(why) = &l.shortfall {
        writeln!(s, "{why}")?;
    }
    let names = |v: &[PathBuf]| v.iter().map(|p| file_name(p)).collect::<Vec<_>>().join(" ");
    match &o.holdout {
        Holdout::Random { fraction, seed } => writeln!(
            s,
            "held out (seed {seed}, fraction {fraction}): {}",
            names(&l.held_out_images)
        )?,
        Holdout::Dir(d) => writeln!(s, "held out: all of {}", d.display())?,
    }
    let region = o.roi.map_or_else(
        || "whole image".to_string(),
        |r| format!("region {}x{} at ({}, {})", r.width, r.height, r.x, r.y),
    );
    writeln!(
        s,
        "scores on every pixel ({region}); grid: the robot's {GRID}x{GRID} grid (blur {}, \
         threshold {}) vs the true mask's",
        config.blur.size(),
        config.threshold
    )?;
    writeln!(
        s,
        "  {:<9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "split", "images", "pixels", "accuracy", "precision", "recall", "IoU", "grid"
    )?;
    for (label, sc) in [("train", &l.train), ("held-out", &l.held_out)] {
        writeln!(
            s,
            "  {label:<9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            sc.images,
            sc.pixels(),
            percent(Some(sc.accuracy())),
            percent(sc.precision()),
            percent(sc.recall()),
            percent(Some(sc.iou())),
            percent(Some(sc.grid_agreement()))
        )?;
    }
    writeln!(s, "wrote {}", o.output.display())?;
    Ok((l, s))
}

/// Options of `trajguide threshold score`.
#[derive(Clone, Debug)]
pub struct ScoreOptions {
    /// The tree file (one tree, or a set).
    pub tree: PathBuf,
    /// Which tree of a set: its name (or `sim_<name>`); the only tree when `None`.
    pub name: Option<String>,
    /// Survey images.
    pub images: PathBuf,
    /// Their masks.
    pub masks: PathBuf,
    /// Blur used by the robot.
    pub blur: Blur,
    /// Binarisation threshold used by the robot.
    pub binarize: u8,
    /// Region of interest used by the robot.
    pub roi: Option<Roi>,
}

/// Scores an existing tree on a survey it may never have seen: the same pixel and grid scores
/// as `threshold train` reports per split. Writes nothing.
pub fn score(o: &ScoreOptions) -> Result<(Scores, String)> {
    let set = crate::commands::suite::tree_for(o.name.as_deref().unwrap_or(""), Some(&o.tree))
        .or_else(|e| match &o.name {
            None => bail!(
                "{}: has several trees; name one with --name",
                o.tree.display()
            ),
            Some(_) => Err(e),
        })?;
    let tree = &set.trees()[0];
    let config = Config::new()
        .with_blur(o.blur)
        .with_threshold(o.binarize)
        .with_grid(GRID, GRID)
        .with_roi(o.roi);
    let images = survey_images(&o.images)?;
    let bar = crate::progress::bar(images.len() as u64, "score");
    let mut set = Vec::with_capacity(images.len());
    for p in &images {
        set.push(Labelled::load(p, &o.masks, &config)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let sc = scores(tree, &set, &config)?;
    let text = format!(
        "tree \"{}\" on {} ({} images, {} pixels): accuracy {}, precision {}, recall {}, IoU {}, grid {}\n",
        tree.name(),
        o.images.display(),
        sc.images,
        sc.pixels(),
        percent(Some(sc.accuracy())),
        percent(sc.precision()),
        percent(sc.recall()),
        percent(Some(sc.iou())),
        percent(Some(sc.grid_agreement()))
    );
    Ok((sc, text))
}
