//! `trajguide sim`: one closed-loop run in the simulated world, headless
//! ([`crate::simulate`] does the work; `demo` runs it too).

use anyhow::Result;

pub use crate::simulate::SimOptions as Args;

/// Runs the command.
pub fn run(o: &Args) -> Result<String> {
    crate::simulate::run(o)
}
