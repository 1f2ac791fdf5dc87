//! What ships inside the binary (see `assets/README.md`): the trained models, the colour trees
//! they were trained with, the simulator's hand-made trees and the sample frame; and tree
//! files read the way every command reads them.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use trajguide_core::TreeSet;

/// The shipped models, by name.
pub const SHIPPED: &[(&str, &[u8])] = &[
    ("mlp", include_bytes!("../../assets/models/mlp_i8.tgm")),
    ("mlp-f32", include_bytes!("../../assets/models/mlp_f32.tgm")),
    ("cnn", include_bytes!("../../assets/models/cnn_i8.tgm")),
    ("cnn-f32", include_bytes!("../../assets/models/cnn_f32.tgm")),
];

/// The names of [`SHIPPED`], for messages.
pub const SHIPPED_NAMES: &str = "mlp, mlp-f32, cnn, cnn-f32";

/// The learned tree for the simulator's default (yellow) tape, shipped with the models.
pub const SHIPPED_TREE: &[u8] = include_bytes!("../../assets/trees/yellow.json");

/// Hand-made trees for the simulator's tape colours, named `sim_<colour>` (see the file's note).
pub const SIM_TREES: &[u8] = include_bytes!("../../assets/trees/sim_colors.json");

/// The sample frame: a real on-board frame (RacingRobot, MIT licence), decoded by OpenCV and
/// stored losslessly.
pub const SAMPLE_FRAME: &[u8] = include_bytes!("../../assets/sample/frame.png");

/// The colour tree for the sample frame's yellow-green line.
pub const SAMPLE_TREE: &[u8] = include_bytes!("../../assets/trees/sample.json");

/// A shipped model's bytes by name.
pub fn shipped_model(name: &str) -> Option<&'static [u8]> {
    SHIPPED.iter().find(|(n, _)| *n == name).map(|(_, b)| *b)
}

/// A model given as a shipped model's name or a file path: its bytes.
pub fn model_bytes(name_or_path: &Path) -> Result<Vec<u8>> {
    if let Some(bytes) = name_or_path.to_str().and_then(shipped_model) {
        return Ok(bytes.to_vec());
    }
    crate::paths::read(name_or_path)
}

/// A tree file (one tree or a set).
pub fn read_tree(p: &Path) -> Result<TreeSet> {
    let b = crate::paths::read(p)?;
    TreeSet::from_json(&b).map_err(|e| anyhow!("{}: {e}", p.display()))
}

/// The built-in tree for a tape colour, as a one-tree set.
pub fn sim_tree(color: &str) -> Result<TreeSet> {
    let all = TreeSet::from_json(SIM_TREES).map_err(|e| anyhow!("built-in trees: {e}"))?;
    let (_, tree) = all
        .get(&format!("sim_{color}"))
        .with_context(|| format!("no built-in tree for `{color}` tape"))?;
    let mut one = TreeSet::new();
    one.push(tree.clone()).map_err(|(_, e)| anyhow!("{e}"))?;
    Ok(one)
}

/// The default tree for a tape colour: the learned, shipped one for yellow (the simulator's
/// default tape, and the tree the shipped models were trained with), the hand-made ones for the
/// other colours.
pub fn default_tree(color: &str) -> Result<TreeSet> {
    if color == "yellow" {
        return TreeSet::from_json(SHIPPED_TREE).map_err(|e| anyhow!("shipped tree: {e}"));
    }
    sim_tree(color)
}

/// The one-tree set that follows tape of `color`: from `file`, the tree named `color` (or
/// `sim_<color>`, as in the built-in set), or its only tree; without a file, [`default_tree`].
pub fn tree_for(color: &str, file: Option<&Path>) -> Result<TreeSet> {
    let Some(path) = file else {
        return default_tree(color);
    };
    let all = read_tree(path)?;
    let tree = match all.get(color).or_else(|| all.get(&format!("sim_{color}"))) {
        Some((_, t)) => t.clone(),
        None if all.trees().len() == 1 => all.trees()[0].clone(),
        None => bail!(
            "{}: no tree named `{color}` (it has {})",
            path.display(),
            all.trees()
                .iter()
                .map(|t| t.name())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut one = TreeSet::new();
    one.push(tree).map_err(|(_, e)| anyhow!("{e}"))?;
    Ok(one)
}
