//! # trajguide-tools
//!
//! The library behind the `trajguide` command-line tool. [`commands`] holds one module per
//! subcommand (its options and its printed text); the modules beside it do the work, and are
//! what the commands, the tests and other programs call:
//!
//! - [`assets`] — the shipped models and trees, and tree files read the one way.
//! - [`world`] — simulated worlds: tracks by name, test conditions, speeds, tape colours,
//!   light, and the world options (`--gaps`, `--camera-height`, ...).
//! - [`controller`] — what steers a simulated run (baseline, expert, model) and one drive.
//! - [`animation`] — the animated GIF of a simulated run (camera, grid, top view).
//! - [`simulate`] — one closed-loop run with its report and picture (`sim`, `demo`).
//! - [`trace`] — a simulated run's every step as CSV (`sim --trace`).
//! - [`suite`] — many runs on all cores, grouped into the acceptance table.
//! - [`synth`] — generated demonstrations and survey images.
//! - [`colour_tree`] — colour trees learned from surveys and scored on them.
//! - [`data`] — the one dataset CSV reader: labelled rows, or grids alone; splits, mirroring.
//! - [`train`] — the paper's networks trained with candle.
//! - [`model`] — Keras, ONNX and safetensors source models, lowered and quantised.
//! - [`convert`] — source model to checked `.tgm` file.
//! - [`network`] — running `.tgm` models: either precision's engine, the naive reference.
//! - [`metrics`] — MAE, RMSE and argmax agreement beside the paper's numbers.
//! - [`pipeline`] — the preprocessing options and the check of a model against them.
//! - [`stages`] — the plain, full-frame, stage-by-stage preprocessing: the test oracle for the
//!   fused streaming pass of `trajguide-core`, and the source of the `--stages` pictures.
//! - [`pictures`], [`chart`] — PNG renderings of frames, masks, grids and line charts.
//! - [`robot`] — what `drive` and `record` share on the robot: the motor controller,
//!   robot.json, Ctrl-C and keyboard teleoperation.
//! - [`parallel`] — independent jobs on all cores (rayon).
//! - [`progress`] — progress bars.
//! - [`atomic`], [`paths`] — outputs written to a temporary name and renamed; an output never
//!   replaces an input.
//! - [`bounds`] — the range of every numeric option, checked as the command line is parsed.
//! - [`web`] — the live view and browser teleop behind `--web` (`docs/live-view.md`).
//! - [`output`] — printing that cannot panic; a closed stdout ends a command quietly.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod animation;
pub mod assets;
pub mod atomic;
pub mod bounds;
pub mod chart;
pub mod colour_tree;
pub mod commands;
pub mod controller;
pub mod convert;
pub mod data;
pub mod metrics;
pub mod model;
pub mod network;
pub mod output;
pub mod parallel;
pub mod paths;
pub mod pictures;
pub mod pipeline;
pub mod progress;
pub mod robot;
pub mod simulate;
pub mod stages;
pub mod suite;
pub mod synth;
pub mod trace;
pub mod train;
pub mod web;
pub mod world;
