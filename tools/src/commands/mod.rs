//! The subcommands of `trajguide`, one module each: its options (a `clap::Args` struct, or
//! the options struct of the library module that does the work) and the text it prints.
//! `main.rs` parses the command line and calls [`run`]. No command module uses another's
//! work; what several commands share lives in the library modules beside `commands`.
//!
//! Grouped by what users do (`docs/cli.md`):
//! - start: `demo`;
//! - colour: `threshold train|score`;
//! - data: `capture`, `record`, `preprocess`, `dataset synth|survey|dagger`;
//! - learning: `train`, `model convert|inspect|infer|eval`;
//! - driving: `drive`, and `stream` (the guide for another program);
//! - simulation: `sim`, `suite`, `transfer`.

pub mod capture;
pub mod dataset;
pub mod demo;
pub mod drive;
pub mod model;
pub mod preprocess;
pub mod record;
pub mod sim;
pub mod stream;
pub mod suite;
pub mod threshold;
pub mod train;
pub mod transfer;

use anyhow::Result;

/// A `trajguide` subcommand and its options.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum Command {
    /// The main job: the shipped int8 MLP drives the simulator on a track it was not trained
    /// on, in low light with objects across the tape; prints the report and writes the run
    /// picture and report to --output.
    Demo(demo::Args),
    /// Colour trees: learn one from a survey, or score one.
    #[command(subcommand)]
    Threshold(threshold::ThresholdCommand),
    /// Camera frames to PNG files: survey images for `threshold train` (paint a mask beside
    /// each, white = line) or frames to replay with `drive --camera DIR`.
    Capture(capture::CaptureOptions),
    /// Drives the robot by hand and records a dataset: each frame's grid with the
    /// teleoperated command (unit length), its time and a `bad` flag the `b` key sets for the
    /// last seconds. Keys: arrows or wasd steer, space stops, b marks bad, q ends.
    Record(record::RecordOptions),
    /// Frames → binary grids (CSV or PNG), with pictures of every stage.
    ///
    /// Without --input and --tree it runs on the bundled sample frame and tree and writes the
    /// stage pictures to ./trajguide-demo/.
    Preprocess(preprocess::Args),
    /// Datasets for training, made in the simulator.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Trains the paper's MLP or 1D CNN (candle, CPU) on a dataset CSV; writes the model
    /// (.safetensors, for `model convert`), the loss curves (.loss.csv, .loss.png) and the
    /// test metrics (.metrics.json) beside it.
    Train(train::Args),
    /// Model files: convert, inspect, infer, evaluate.
    #[command(subcommand)]
    Model(model::ModelCommand),
    /// Drives the robot live: camera frames through the guide's loop (preprocessing, network,
    /// safety) to the motor controller, with a status line on a terminal; every stop is
    /// printed with its reason, and the end of the frames or any fault stops the motors
    /// before exit.
    Drive(drive::DriveOptions),
    /// The robot's guide for another program: frames on stdin (a header line, then the
    /// bytes), one JSON line per frame on stdout with the network's output, the direction, the
    /// line rule's verdict, the safety state and the wheel command.
    Stream(stream::Args),
    /// Runs the closed loop in the simulated world, headless, and reports how it drove.
    Sim(sim::Args),
    /// Closed-loop acceptance: each controller on many unseen generated tracks in each
    /// condition; prints completion and cross-track error.
    Suite(suite::Args),
    /// The paper's colour-transfer test: per tape colour a varied survey, `threshold train`
    /// (depth auto, scored on a second survey), then the suite drives the models with the
    /// learned trees on unseen tracks; prints the trees' scores and the suite table.
    Transfer(transfer::TransferOptions),
    /// `model convert` (the earlier spelling).
    #[command(hide = true)]
    Convert(model::ConvertArgs),
    /// `model inspect` (the earlier spelling).
    #[command(hide = true)]
    Inspect(model::InspectArgs),
    /// `model infer` (the earlier spelling).
    #[command(hide = true)]
    Infer(model::InferArgs),
    /// `model eval` (the earlier spelling).
    #[command(hide = true)]
    Eval(model::eval::Args),
}

impl Command {
    /// Whether the command trains networks (the process then sets up its allocator for it
    /// before any thread starts: `train::prepare_process`).
    pub fn trains(&self) -> bool {
        matches!(
            self,
            Command::Train(_) | Command::Dataset(dataset::DatasetCommand::Dagger(_))
        )
    }
}

/// Runs a command; returns the text to print on stdout.
pub fn run(command: &Command) -> Result<String> {
    use model::ModelCommand as M;
    match command {
        Command::Demo(a) => demo::run(a),
        Command::Threshold(c) => threshold::run(c),
        Command::Capture(o) => capture::run(o),
        Command::Record(o) => record::run(o),
        Command::Preprocess(a) => preprocess::run(&a.options()?),
        Command::Dataset(c) => dataset::run(c),
        Command::Train(o) => train::run(o),
        Command::Model(c) => model::run(c),
        Command::Drive(o) => drive::run(o),
        Command::Stream(a) => stream::run(a),
        Command::Sim(o) => sim::run(o),
        Command::Suite(o) => suite::run(o),
        Command::Transfer(o) => transfer::run(o),
        Command::Convert(a) => model::run(&M::Convert(a.clone())),
        Command::Inspect(a) => model::run(&M::Inspect(a.clone())),
        Command::Infer(a) => model::run(&M::Infer(a.clone())),
        Command::Eval(a) => model::run(&M::Eval(a.clone())),
    }
}
