//! Colour trees learned from survey images and masks (CART, Gini), and scored on surveys: the
//! work of `trajguide threshold train` and `threshold score`, and of `transfer`.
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

mod fit;
mod scores;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Value, json};
use trajguide_core::preprocess::{Blur, Config, Roi};
use trajguide_core::tree::Node;
use trajguide_core::{Tree, TreeSet};

use crate::data;
pub use fit::DEFAULT_NEGATIVES_PER_LINE;
use fit::{Fitted, fit, node_json, training_samples};
pub use scores::Scores;
use scores::{Labelled, file_name, mask_for, pixel_scores, round4, scores, survey_images};

/// Deepest tree `--max-depth` accepts: depth 4 is at most 31 nodes, well inside the core's 63.
pub const MAX_DEPTH: usize = 4;
/// `--max-depth auto` picks the shallowest depth whose held-out IoU is within this of the best.
pub const AUTO_TOLERANCE: f64 = 0.005;
/// Grid side of the agreement score (the robot's 32x32 grid).
pub const GRID: usize = 32;
/// Training samples every `SAMPLE_STEP`-th pixel in each direction (scores use all pixels).
pub(crate) const SAMPLE_STEP: usize = 4;
/// linfa-trees' default: a split must lower the Gini impurity by at least this.
pub(crate) const MIN_IMPURITY_DECREASE: f64 = 0.00001;

/// A setting that is a number or `auto` (tried over a range, the best kept).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrAuto {
    /// This value.
    Fixed(usize),
    /// Try several and keep the best on the held-out images.
    Auto,
}

impl std::fmt::Display for OrAuto {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OrAuto::Fixed(n) => write!(f, "{n}"),
            OrAuto::Auto => f.write_str("auto"),
        }
    }
}

/// Parses `auto` or a number in `range`; `what` names it in the error, `why` explains the range.
fn parse_or_auto(
    s: &str,
    range: std::ops::RangeInclusive<usize>,
    what: &str,
    why: &str,
) -> Result<OrAuto> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(OrAuto::Auto);
    }
    match s.trim().parse::<usize>() {
        Ok(n) if range.contains(&n) => Ok(OrAuto::Fixed(n)),
        _ => bail!(
            "{what} `{s}` is not {} to {} or auto{why}",
            range.start(),
            range.end()
        ),
    }
}

/// How deep the tree may grow: at most this many splits from root to leaf,
/// 1..=[`MAX_DEPTH`], or `auto`: fit depths 1..=[`MAX_DEPTH`] and keep the shallowest whose
/// held-out IoU is within [`AUTO_TOLERANCE`] of the best.
pub type Depth = OrAuto;

/// Parses `--max-depth`: `1` to `4`, or `auto` (a colour tree has at most 31 nodes at depth 4,
/// well inside the core's limit).
pub fn parse_depth(s: &str) -> Result<Depth> {
    let why = format!(
        " (a colour tree has at most {} nodes)",
        trajguide_core::tree::MAX_NODES
    );
    parse_or_auto(s, 1..=MAX_DEPTH, "--max-depth", &why)
}

/// How many non-line training samples to keep per line sample, 1..=100 (1 = balanced classes),
/// or `auto`: try each of [`AUTO_NEGATIVES`] and keep the tree with the best held-out IoU.
pub type Negatives = OrAuto;

/// What `--negatives-per-line auto` tries.
pub const AUTO_NEGATIVES: [usize; 4] = [1, 2, 4, 8];

/// Parses `--negatives-per-line`: `1` to `100`, or `auto`.
pub fn parse_negatives(s: &str) -> Result<Negatives> {
    parse_or_auto(s, 1..=100, "--negatives-per-line", "")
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
    // The survey directories too: the tree is not written among the images it learns from.
    inputs.extend([o.images.clone(), o.masks.clone(), held_masks.clone()]);
    if let Holdout::Dir(dir) = &o.holdout {
        inputs.push(dir.clone());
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
            } else if p.exists() {
                bail!("--append {}: not a file", p.display());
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
    let set = match &o.name {
        Some(name) => crate::assets::tree_for(name, Some(&o.tree))?,
        None => {
            // A file that cannot be read or parsed says so; only a readable set of several
            // trees asks for a name.
            let all = crate::assets::read_tree(&o.tree)?;
            if all.trees().len() != 1 {
                bail!(
                    "{}: has {} trees; name one with --name",
                    o.tree.display(),
                    all.trees().len()
                );
            }
            all
        }
    };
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
