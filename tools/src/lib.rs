//! # trajguide-tools
//!
//! The library behind the `trajguide` command-line tool.
//!
//! - [`stages`] — the plain, full-frame, stage-by-stage preprocessing: the test oracle for the
//!   fused streaming pass of `trajguide-core`, and the source of the `--stages` pictures.
//! - [`pictures`] — PNG renderings of frames, masks and grids.
//! - [`chart`] — line charts (loss curves, predictions) as PNG-ready images.
//! - [`commands`] — the subcommands.
//! - [`model`] — Keras-style source models, readers and their conversion to `.tgm` files.
//! - [`progress`] — progress bars.
//! - [`data`] — labelled dataset CSVs: reading, splitting, mirroring.
//! - [`train`] — the paper's networks trained with candle.
//! - [`metrics`] — MAE, RMSE and argmax agreement beside the paper's numbers.
//! - [`pipeline`] — the preprocessing options (`--blur`, `--binarize`, `--grid`, `--roi`) and
//!   the check of a model against them.
//! - [`atomic`] — files written to a temporary name and renamed into place.
//! - [`paths`] — inputs remembered, outputs checked: an output never replaces an input.
//! - [`bounds`] — the range of every numeric option, checked as the command line is parsed.
//! - [`output`] — printing that cannot panic; a closed stdout ends a command quietly.
//! - [`robot`] — what `drive` and `record` share on the robot: the motor controller, robot.json,
//!   Ctrl-C and keyboard teleoperation.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod atomic;
pub mod bounds;
pub mod chart;
pub mod commands;
pub mod data;
pub mod metrics;
pub mod model;
pub mod output;
pub mod paths;
pub mod pictures;
pub mod pipeline;
pub mod progress;
pub mod robot;
pub mod stages;
pub mod train;
pub mod workers;
pub mod world;
