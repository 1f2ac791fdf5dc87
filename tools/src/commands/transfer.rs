//! `trajguide transfer`: the paper's colour-transfer experiment, end to end. For each tape
//! colour: a varied survey without decoys of the tape's hue, a held-out one with another seed,
//! `threshold train` on the first (depth and class ratio `auto`), then `suite` with the learned tree — models trained on yellow tape
//! driving tape they never saw, on unseen tracks, in each condition.
//!
//! Writes `OUTPUT/trees.json` (every learned tree, with its training record),
//! `OUTPUT/report.json` (every run) and keeps the surveys under `OUTPUT/survey_<colour>/`.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use super::{dataset, suite, threshold};

/// Options of `trajguide transfer`.
#[derive(Clone, Debug)]
pub struct TransferOptions {
    /// Tape colours to learn and drive.
    pub colors: Vec<String>,
    /// Survey images per colour (training).
    pub survey: usize,
    /// Held-out survey images per colour.
    pub holdout: usize,
    /// Seed of the training surveys.
    pub seed: u64,
    /// Seed of the held-out surveys.
    pub holdout_seed: u64,
    /// The suite to run with the learned trees (its `colors` and `tree` are set here).
    pub suite: suite::SuiteOptions,
    /// Output directory.
    pub output: PathBuf,
}

/// Runs the command.
pub fn run(o: &TransferOptions) -> Result<String> {
    if o.colors.is_empty() {
        bail!("--colors is empty");
    }
    if o.survey < 2 || o.holdout < 1 {
        bail!("--survey needs at least 2 images and --holdout at least 1");
    }
    // Everything the suite will need is checked before the surveys are drawn.
    crate::robot::settings::read(o.suite.config.as_deref())?;
    for c in &o.suite.controllers {
        super::sim::Controller::parse(c)?;
    }
    for c in &o.suite.conditions {
        super::suite::condition(c)?;
    }
    crate::paths::create_output_dir(&o.output)?;
    let trees = o.output.join("trees.json");
    if trees.exists() {
        std::fs::remove_file(&trees)
            .with_context(|| format!("cannot replace {}", trees.display()))?;
    }
    let mut s = String::new();
    writeln!(
        s,
        "{:<7} {:>5} {:>9} {:>9} {:>9} {:>9}   (held-out survey, {} images)",
        "colour", "depth", "precision", "recall", "IoU", "grid", o.holdout
    )?;
    for color in &o.colors {
        let (train_dir, held_dir) = (
            o.output.join(format!("survey_{color}")),
            o.output.join(format!("holdout_{color}")),
        );
        for (dir, count, seed) in [
            (&train_dir, o.survey, o.seed),
            (&held_dir, o.holdout, o.holdout_seed),
        ] {
            if dir.exists() {
                std::fs::remove_dir_all(dir)
                    .with_context(|| format!("cannot clear {}", dir.display()))?;
            }
            dataset::survey(&dataset::SurveyOptions {
                color: color.clone(),
                count,
                seed,
                plain: false,
                light: "mixed".into(),
                no_decoys: true,
                output: dir.clone(),
            })?;
        }
        let mut t =
            threshold::TrainOptions::new(train_dir.clone(), train_dir, color, trees.clone());
        t.holdout = threshold::Holdout::Dir(held_dir);
        t.max_depth = threshold::Depth::Auto;
        t.negatives_per_line = threshold::Negatives::Auto;
        t.append = Some(trees.clone());
        t.blur = o.suite.preprocess.config()?.blur;
        let (learned, _) = threshold::train_scored(&t)?;
        let h = &learned.held_out;
        let pct = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{:.1} %", 100.0 * v));
        writeln!(
            s,
            "{color:<7} {:>5} {:>9} {:>9} {:>9} {:>9}",
            learned.tree.depth(),
            pct(h.precision()),
            pct(h.recall()),
            pct(Some(h.iou())),
            pct(Some(h.grid_agreement())),
        )?;
    }
    let mut so = o.suite.clone();
    so.colors = o.colors.clone();
    so.tree = Some(trees.clone());
    so.report = Some(o.output.join("report.json"));
    s.push('\n');
    s.push_str(&suite::run(&so)?);
    writeln!(s, "trees in {}", trees.display())?;
    Ok(s)
}
