//! The subcommands of `trajguide`, one module each; `main.rs` only parses arguments.

pub mod capture;
pub mod dagger;
pub mod dataset;
pub mod drive;
pub mod eval;
pub mod nn;
pub mod preprocess;
pub mod record;
pub mod sim;
pub mod suite;
pub mod threshold;
pub mod transfer;
