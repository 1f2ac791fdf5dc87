//! `trajguide threshold train|score`: colour trees learned from survey images and masks, and
//! scored on surveys ([`crate::colour_tree`] does the work).

use std::path::PathBuf;

use anyhow::Result;

use crate::bounds;
use crate::colour_tree::{
    self, DEFAULT_NEGATIVES_PER_LINE, Depth, Holdout, Negatives, ScoreOptions, TrainOptions,
    parse_depth, parse_negatives,
};
use crate::pipeline::{parse_blur, parse_roi};

/// What `trajguide threshold` does.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum ThresholdCommand {
    /// Learns a colour tree (CART, Gini, balanced classes) from survey images and masks
    /// (white = line), after the same region of interest, blur and HSV conversion the robot
    /// uses; prints the tree, the depth reached, and per split (train, held-out) pixel
    /// accuracy, precision, recall and IoU of line pixels and the 32x32 grid agreement.
    Train(TrainArgs),
    /// Scores an existing tree on a survey (images and masks, white = line): pixel accuracy,
    /// precision, recall and IoU of line pixels, and the 32x32 grid agreement, after the
    /// robot's region of interest, blur and threshold. Writes nothing.
    Score(ScoreArgs),
}

/// Options of `trajguide threshold train`.
#[derive(clap::Args, Clone, Debug)]
pub struct TrainArgs {
    /// Directory of survey images.
    #[arg(long)]
    pub images: PathBuf,
    /// Directory of masks (`<stem>_mask.png` or `<stem>.png`); may be the images directory.
    #[arg(long)]
    pub masks: PathBuf,
    /// Tree depth, 1 to 4, or `auto` (the shallowest whose held-out IoU is within 0.5
    /// points of the best).
    #[arg(long, default_value = "2", allow_hyphen_values = true, value_parser = bounds::parsed(parse_depth))]
    pub max_depth: Depth,
    /// Held out at random: this share of the images (at least one).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.2, value_parser = bounds::open64())]
    pub holdout_fraction: f64,
    /// Seed of the held-out choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A separate held-out survey (images and masks); then all of --images trains.
    #[arg(long, conflicts_with_all = ["holdout_fraction", "seed"])]
    pub holdout: Option<PathBuf>,
    /// Region of interest, x,y,w,h in pixels (as `preprocess --roi`).
    #[arg(long, allow_hyphen_values = true, value_parser = bounds::checked(parse_roi))]
    pub roi: Option<String>,
    /// Colour name.
    #[arg(long, default_value = "line")]
    pub name: String,
    /// Blur kernel size the robot uses.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::blur)]
    pub blur: usize,
    /// Binarisation threshold the robot uses (for the grid agreement).
    #[arg(long, default_value_t = 127, allow_hyphen_values = true)]
    pub binarize: u8,
    /// Non-line training samples per line sample, 1 to 100: 1 balances the classes (more
    /// recall), more favours precision; `auto` tries 1, 2, 4 and 8 and keeps the best
    /// held-out IoU.
    #[arg(long, allow_hyphen_values = true, default_value_t = Negatives::Fixed(DEFAULT_NEGATIVES_PER_LINE), value_parser = bounds::parsed(parse_negatives))]
    pub negatives_per_line: Negatives,
    /// Add the tree to this set file (replacing a tree of the same name).
    #[arg(long)]
    pub append: Option<PathBuf>,
    /// Output JSON.
    #[arg(long)]
    pub output: PathBuf,
}

/// Options of `trajguide threshold score`.
#[derive(clap::Args, Clone, Debug)]
pub struct ScoreArgs {
    /// Tree file (one tree, or a set with --name).
    #[arg(long)]
    pub tree: PathBuf,
    /// The tree's name in a set (`blue` also finds `sim_blue`).
    #[arg(long)]
    pub name: Option<String>,
    /// Directory of survey images.
    #[arg(long)]
    pub images: PathBuf,
    /// Directory of masks; the images directory when not given.
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Region of interest, x,y,w,h in pixels (as `preprocess --roi`).
    #[arg(long, allow_hyphen_values = true, value_parser = bounds::checked(parse_roi))]
    pub roi: Option<String>,
    /// Blur kernel size the robot uses.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::blur)]
    pub blur: usize,
    /// Binarisation threshold the robot uses.
    #[arg(long, default_value_t = 127, allow_hyphen_values = true)]
    pub binarize: u8,
}

/// Runs a `threshold` subcommand.
pub fn run(c: &ThresholdCommand) -> Result<String> {
    match c {
        ThresholdCommand::Train(a) => {
            if let Some(p) = a.append.as_ref().filter(|p| !p.exists()) {
                // A typo must not pass for the set that was meant.
                crate::output::stderr(&format!(
                    "note: --append {} does not exist: the tree starts a new set\n",
                    p.display()
                ));
            }
            colour_tree::train(&TrainOptions {
                images: a.images.clone(),
                masks: a.masks.clone(),
                holdout: match &a.holdout {
                    Some(dir) => Holdout::Dir(dir.clone()),
                    None => Holdout::Random {
                        fraction: a.holdout_fraction,
                        seed: a.seed,
                    },
                },
                max_depth: a.max_depth,
                name: a.name.clone(),
                blur: parse_blur(a.blur)?,
                binarize: a.binarize,
                roi: a.roi.as_deref().map(parse_roi).transpose()?,
                append: a.append.clone(),
                output: a.output.clone(),
                negatives_per_line: a.negatives_per_line,
            })
        }
        ThresholdCommand::Score(a) => colour_tree::score(&ScoreOptions {
            tree: a.tree.clone(),
            name: a.name.clone(),
            masks: a.masks.clone().unwrap_or_else(|| a.images.clone()),
            images: a.images.clone(),
            blur: parse_blur(a.blur)?,
            binarize: a.binarize,
            roi: a.roi.as_deref().map(parse_roi).transpose()?,
        })
        .map(|(_, text)| text),
    }
}
