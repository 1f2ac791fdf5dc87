//! `trajguide suite`: the closed-loop acceptance table ([`crate::suite`] does the work;
//! `transfer` and `dataset dagger` run it too).

use anyhow::Result;

pub use crate::suite::SuiteOptions as Args;

/// Runs the command.
pub fn run(o: &Args) -> Result<String> {
    crate::suite::run(o)
}
