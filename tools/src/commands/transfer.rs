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

use crate::colour_tree as threshold;
use crate::controller::Controller;
use crate::suite::{self, SuiteOptions};
use crate::synth::{self as dataset, SurveyOptions};
use crate::world::{Lighting, Tape};
use crate::{bounds, world};

/// Options of `trajguide transfer`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct TransferOptions {
    /// Tape colours to learn and drive (the shipped models were trained on yellow).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "blue,red,green,black"
    )]
    pub colors: Vec<Tape>,
    /// Survey images per colour for training.
    #[arg(long, allow_hyphen_values = true, default_value_t = 200, value_parser = bounds::count::<usize>(1, 100_000))]
    pub survey: usize,
    /// Held-out survey images per colour.
    #[arg(long, allow_hyphen_values = true, default_value_t = 40, value_parser = bounds::count::<usize>(1, 100_000))]
    pub holdout: usize,
    /// Seed of the training surveys.
    #[arg(long, default_value_t = 21)]
    pub seed: u64,
    /// Seed of the held-out surveys.
    #[arg(long, default_value_t = 901)]
    pub holdout_seed: u64,
    /// Tracks per condition and colour.
    #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
    pub tracks: usize,
    /// Seed of the first track (training used 1000..1059).
    #[arg(long, default_value_t = 7000)]
    pub first_seed: u64,
    /// Controllers: mlp, mlp-f32, cnn, cnn-f32, baseline, expert or .tgm files.
    #[arg(long, value_delimiter = ',', default_value = "mlp,cnn,baseline")]
    pub controllers: Vec<String>,
    /// Conditions (as `suite --conditions`).
    #[arg(long, value_delimiter = ',', default_value = "full,low,clutter,occlusion", value_parser = bounds::checked(world::condition))]
    pub conditions: Vec<String>,
    /// robot.json.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory (surveys, trees.json, report.json).
    #[arg(long, default_value = "trajguide-transfer")]
    pub output: PathBuf,
}

impl TransferOptions {
    /// The suite run with the learned trees (its `colors`, `tree` and `report` are set by
    /// [`run`]).
    fn suite(&self) -> SuiteOptions {
        SuiteOptions {
            tracks: self.tracks,
            first_seed: self.first_seed,
            controllers: self.controllers.clone(),
            conditions: self.conditions.clone(),
            config: self.config.clone(),
            ..SuiteOptions::default()
        }
    }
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
    let mut so = o.suite();
    crate::robot::settings::read(so.config.as_deref())?;
    for c in &so.controllers {
        Controller::parse(c)?;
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
    for &color in &o.colors {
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
            dataset::survey(&SurveyOptions {
                color,
                count,
                seed,
                plain: false,
                light: Lighting::Mixed,
                no_decoys: true,
                output: dir.clone(),
            })?;
        }
        let mut t =
            threshold::TrainOptions::new(train_dir.clone(), train_dir, color.name(), trees.clone());
        t.holdout = threshold::Holdout::Dir(held_dir);
        t.max_depth = threshold::Depth::Auto;
        t.negatives_per_line = threshold::Negatives::Auto;
        t.append = Some(trees.clone());
        t.blur = so.preprocess.config()?.blur;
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
    so.colors = o.colors.clone();
    so.tree = Some(trees.clone());
    so.report = Some(o.output.join("report.json"));
    s.push('\n');
    s.push_str(&suite::run(&so)?);
    writeln!(s, "trees in {}", trees.display())?;
    Ok(s)
}
