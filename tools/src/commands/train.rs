//! `trajguide train`: the paper's MLP or 1D CNN trained on a dataset CSV ([`crate::train`]
//! does the work; `dataset dagger` retrains with it every round).

use anyhow::Result;

pub use crate::train::Options as Args;

/// Runs the command.
pub fn run(o: &Args) -> Result<String> {
    crate::train::run(o)
}
