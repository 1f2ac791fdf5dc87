//! `trajguide`: the command-line tool. Argument parsing only; the work is in
//! `trajguide_tools::commands`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use trajguide_hal_linux::files::RawSpec;
use trajguide_tools::commands::{
    capture, dagger, dataset, drive, eval, nn, preprocess, record, sim, suite, threshold, transfer,
};
use trajguide_tools::pipeline::PreprocessArgs;
use trajguide_tools::robot::RobotArgs;
use trajguide_tools::train;
use trajguide_tools::{bounds, output};

#[derive(Parser)]
#[command(
    name = "trajguide",
    version,
    about = "Camera-only line following: tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Converts a trained model (trajguide .safetensors, Keras .keras or .h5, or ONNX) into a
    /// `.tgm` model file, recording the preprocessing it was trained with.
    Convert {
        /// Source model file.
        #[arg(long)]
        input: PathBuf,
        /// Output model file (.tgm).
        #[arg(long)]
        output: PathBuf,
        /// f32 or i8 (int8 needs --calibration).
        #[arg(long, default_value = "f32")]
        precision: String,
        /// Dataset CSV for int8 calibration.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Colour tree the training data was made with (its name is recorded).
        #[arg(long)]
        tree: Option<PathBuf>,
        /// The preprocessing of the training data (recorded; the robot must use the same).
        #[command(flatten)]
        preprocess: PreprocessArgs,
    },
    /// Runs the closed loop in the simulated world, headless, and reports how it drove.
    Sim {
        /// oval, figure8, s-curve, random:SEED (gentle) or hard:SEED (0.3 m turns, a hairpin,
        /// chicanes).
        #[arg(long, default_value = "oval")]
        track: String,
        /// baseline, expert, or a model file (.tgm).
        #[arg(long, default_value = "baseline")]
        controller: String,
        /// Colour tree; default: the bundled tree for the simulator's yellow tape.
        #[arg(long)]
        tree: Option<PathBuf>,
        /// full or low.
        #[arg(long, default_value = "full")]
        light: String,
        /// Camera frames per second.
        #[arg(long, allow_hyphen_values = true, default_value_t = 6.0, value_parser = bounds::positive(60.0))]
        fps: f32,
        /// Top speed v_max (m/s).
        #[arg(long, allow_hyphen_values = true, default_value_t = 0.5, value_parser = bounds::positive(5.0))]
        speed: f32,
        /// Laps to drive.
        #[arg(long, allow_hyphen_values = true, default_value_t = 1, value_parser = bounds::count::<u32>(1, 1000))]
        laps: u32,
        /// Time limit (simulated seconds).
        #[arg(long, allow_hyphen_values = true, default_value_t = 120.0, value_parser = bounds::positive(bounds::MAX_SIM_SECONDS))]
        seconds: f32,
        /// Noise seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Tape colour: yellow, blue, red, green or black.
        #[arg(long, default_value = "yellow")]
        color: String,
        /// Objects on the floor beside the track (a third of them of the tape's hue).
        #[arg(long, allow_hyphen_values = true, default_value_t = 0, value_parser = bounds::count::<usize>(0, 1000))]
        clutter: usize,
        /// Objects lying across the tape.
        #[arg(long, allow_hyphen_values = true, default_value_t = 0, value_parser = bounds::count::<usize>(0, 100))]
        occlusion: usize,
        /// Damaged tape, vignetting, camera mount and latency.
        #[command(flatten)]
        world: trajguide_tools::world::WorldArgs,
        /// Write REPORT.json.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write a top view of the run (PNG).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Save the first camera frame into this directory.
        #[arg(long)]
        frames: Option<PathBuf>,
        /// The robot's preprocessing (must match the model's).
        #[command(flatten)]
        preprocess: PreprocessArgs,
        /// robot.json, the same file the robot uses (speeds, geometry, safety, line rule,
        /// search); --speed overrides its v_max.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Drives the robot live: camera frames through the guide's loop (preprocessing, network,
    /// safety) to the motor controller, with a status line on a terminal; every stop is printed
    /// with its reason, and the end of the frames or any fault stops the motors before exit.
    Drive {
        #[command(flatten)]
        robot: RobotArgs,
        /// mlp, mlp-f32, cnn, cnn-f32 (shipped), baseline or a .tgm file.
        #[arg(long)]
        model: String,
        /// Colour tree JSON the model was trained with.
        #[arg(long)]
        tree: PathBuf,
        /// Print the exact bytes for the motor controller every cycle instead of sending them
        /// (the port is not opened).
        #[arg(long)]
        dry_run: bool,
        /// Append one JSON object per cycle to this file (JSONL).
        #[arg(long)]
        log: Option<PathBuf>,
    },
    /// Camera frames to PNG files: survey images for `threshold train` (paint a mask beside
    /// each, white = line) or frames to replay with `drive --camera DIR`.
    Capture {
        /// `auto` (the D415), /dev/videoN, or a directory of frames.
        #[arg(long, default_value = "auto")]
        camera: String,
        /// Directory for frame_NNNN.png (numbering continues after existing frames).
        #[arg(long)]
        output: PathBuf,
        /// Frames to keep.
        #[arg(long, allow_hyphen_values = true, default_value_t = 40, value_parser = bounds::count::<usize>(1, 1_000_000))]
        count: usize,
        /// Seconds between two kept frames (move the robot or the light between them).
        #[arg(long, allow_hyphen_values = true, default_value_t = 1.0, value_parser = bounds::real(0.0, 3600.0))]
        every: f32,
        /// Camera frame rate (6, 15 or 30 for the D415).
        #[arg(long, allow_hyphen_values = true, default_value_t = 15.0, value_parser = bounds::positive(1000.0))]
        fps: f32,
    },
    /// Drives the robot by hand and records a dataset: each frame's grid with the
    /// teleoperated command (unit length), its time and a `bad` flag the `b` key sets for the
    /// last seconds. Keys: arrows or wasd steer, space stops, b marks bad, q ends.
    Record {
        #[command(flatten)]
        robot: RobotArgs,
        /// `keyboard` (the terminal, raw mode) or `script:FILE` (timed keys, one `SECONDS KEY`
        /// per line).
        #[arg(long, default_value = "keyboard")]
        teleop: String,
        /// The dataset CSV to write (written as OUTPUT.part, renamed at the end).
        #[arg(long)]
        output: PathBuf,
        /// Colour tree JSON; default the shipped yellow-tape tree.
        #[arg(long)]
        tree: Option<PathBuf>,
        /// How far back the `b` key marks rows bad, seconds.
        #[arg(long, allow_hyphen_values = true, default_value_t = 3.0, value_parser = bounds::positive(60.0))]
        bad_seconds: f32,
    },
    /// The main job: the shipped int8 MLP drives the simulator on a track it was not trained
    /// on, in low light with objects across the tape; prints the report and writes the run
    /// picture and report to --output.
    Demo {
        /// oval, figure8, s-curve, random:SEED (training used random:1000..1059) or hard:SEED.
        #[arg(long, default_value = "random:9001")]
        track: String,
        /// Controller: mlp, mlp-f32, cnn, cnn-f32 (shipped), baseline, expert or a .tgm file.
        #[arg(long, default_value = "mlp")]
        controller: String,
        /// Output directory.
        #[arg(long, default_value = "trajguide-demo")]
        output: PathBuf,
    },
    /// Evaluates a model on a dataset CSV: MAE, RMSE and argmax agreement beside the paper's
    /// numbers; --plot draws predicted vs demonstrated velocity over the rows.
    Eval {
        /// Model (.tgm, or .safetensors from `trajguide train`).
        #[arg(long)]
        model: PathBuf,
        /// Dataset CSV.
        #[arg(long)]
        data: PathBuf,
        /// Picture of predicted vs demonstrated velocities (PNG).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Rows drawn in the picture.
        #[arg(long, allow_hyphen_values = true, default_value_t = 600, value_parser = bounds::count::<usize>(1, 1_000_000))]
        plot_rows: usize,
        /// Only the test rows of this train/test/validation split (as `train --split`).
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::checked(train::parse_split))]
        test_split: Option<String>,
        /// Seed of that split (as `train --seed`).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Closed-loop acceptance: each controller on many unseen generated tracks in each
    /// condition; prints completion and cross-track error.
    Suite {
        /// Tracks per condition.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
        tracks: usize,
        /// Seed of the first track (training used 1000..1059).
        #[arg(long, default_value_t = 5000)]
        first_seed: u64,
        /// Track kinds: random (gentle, random:SEED), hard (hard:SEED: 0.3 m turns, a hairpin,
        /// chicanes), figure8, s-curve (one track each; the seed changes noise and objects).
        #[arg(long, value_delimiter = ',', default_value = "random")]
        kinds: Vec<String>,
        /// Speeds and frame rates, V@FPS (m/s @ frames per second); `v_max` of each run.
        #[arg(long, value_delimiter = ',', default_value = "0.5@6")]
        speeds: Vec<String>,
        /// Controllers: mlp, mlp-f32, cnn, cnn-f32, baseline, expert or .tgm files.
        #[arg(long, value_delimiter = ',', default_value = "mlp,cnn,baseline,expert")]
        controllers: Vec<String>,
        /// Conditions: full, low, clutter, occlusion, low+occlusion, gaps, vignette,
        /// camera-high, camera-low, tilt-up, tilt-down, latency.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "full,low,clutter,occlusion"
        )]
        conditions: Vec<String>,
        /// Damaged tape, vignetting, camera mount and latency.
        #[command(flatten)]
        world: trajguide_tools::world::WorldArgs,
        /// Write every run's result (JSON).
        #[arg(long)]
        report: Option<PathBuf>,
        /// Tape colours, each driven in every condition: yellow, blue, red, green, black.
        #[arg(long, value_delimiter = ',', default_value = "yellow")]
        colors: Vec<String>,
        /// Tree set with a tree named after each colour (or one tree for all); default: the
        /// shipped yellow tree and the hand-made trees of the other colours.
        #[arg(long)]
        tree: Option<PathBuf>,
        /// The robot's preprocessing (must match the models').
        #[command(flatten)]
        preprocess: PreprocessArgs,
        /// robot.json, the same file the robot uses (speeds, geometry, safety, line rule,
        /// search).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// The paper's colour-transfer test: per tape colour a varied survey, `threshold train`
    /// (depth auto, scored on a second survey), then the suite drives the models with the
    /// learned trees on unseen tracks; prints the trees' scores and the suite table.
    Transfer {
        /// Tape colours (the shipped models were trained on yellow).
        #[arg(long, value_delimiter = ',', default_value = "blue,red,green,black")]
        colors: Vec<String>,
        /// Survey images per colour for training.
        #[arg(long, allow_hyphen_values = true, default_value_t = 200, value_parser = bounds::count::<usize>(1, 100_000))]
        survey: usize,
        /// Held-out survey images per colour.
        #[arg(long, allow_hyphen_values = true, default_value_t = 40, value_parser = bounds::count::<usize>(1, 100_000))]
        holdout: usize,
        /// Seed of the training surveys.
        #[arg(long, default_value_t = 21)]
        seed: u64,
        /// Seed of the held-out surveys.
        #[arg(long, default_value_t = 901)]
        holdout_seed: u64,
        /// Tracks per condition and colour.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
        tracks: usize,
        /// Seed of the first track (training used 1000..1059).
        #[arg(long, default_value_t = 7000)]
        first_seed: u64,
        /// Controllers: mlp, mlp-f32, cnn, cnn-f32, baseline, expert or .tgm files.
        #[arg(long, value_delimiter = ',', default_value = "mlp,cnn,baseline")]
        controllers: Vec<String>,
        /// Conditions.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "full,low,clutter,occlusion"
        )]
        conditions: Vec<String>,
        /// robot.json.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output directory (surveys, trees.json, report.json).
        #[arg(long, default_value = "trajguide-transfer")]
        output: PathBuf,
    },
    /// Colour trees.
    #[command(subcommand)]
    Threshold(ThresholdCommand),
    /// Trains the paper's MLP or 1D CNN (candle, CPU) on a dataset CSV; writes the model
    /// (.safetensors, for `convert`), the loss curves (.loss.csv, .loss.png) and the test
    /// metrics (.metrics.json) beside it.
    Train {
        /// mlp or cnn.
        #[arg(long, default_value = "mlp")]
        arch: String,
        /// Dataset CSV (p0..p1023,linear,angular[,...]).
        #[arg(long)]
        data: PathBuf,
        /// Most epochs.
        #[arg(long, allow_hyphen_values = true, default_value_t = 50, value_parser = bounds::count::<usize>(1, 100_000))]
        epochs: usize,
        /// Batch size.
        #[arg(long, allow_hyphen_values = true, default_value_t = 32, value_parser = bounds::count::<usize>(1, 65_536))]
        batch: usize,
        /// Adam learning rate.
        #[arg(long, allow_hyphen_values = true, default_value_t = 1e-4, value_parser = bounds::positive64(1.0))]
        lr: f64,
        /// Seed of weights, split, shuffling and dropout.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Add each training row mirrored left-right with angular velocity negated.
        #[arg(long)]
        mirror: bool,
        /// Train/test/validation percentages.
        #[arg(long, allow_hyphen_values = true, default_value = "72/20/8", value_parser = bounds::checked(train::parse_split))]
        split: String,
        /// Stop after this many epochs without a better validation loss.
        #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::count::<usize>(1, 100_000))]
        patience: usize,
        /// Use only the first N rows of the file.
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::count::<usize>(1, 1_000_000_000))]
        max_rows: Option<usize>,
        /// Output model (.safetensors).
        #[arg(long)]
        output: PathBuf,
        /// Continue a stopped run from OUTPUT.checkpoint (saved after every epoch), with the
        /// same data and options; it ends with the same model as a run never stopped.
        #[arg(long)]
        resume: bool,
    },
    /// Datasets for training.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// Prints a model file's header, layers, parameters, sizes and preprocessing settings.
    Inspect {
        /// Model file (.tgm), as the other commands take it.
        #[arg(long, required_unless_present = "path", conflicts_with = "path")]
        model: Option<PathBuf>,
        /// The model file, given without --model (as earlier versions took it).
        #[arg(value_name = "MODEL")]
        path: Option<PathBuf>,
    },
    /// Runs a model over a dataset CSV (p0..p1023 columns; extra columns ignored) and writes
    /// `linear,angular` per row, through the same core engine the firmware uses.
    Infer {
        /// Model file (.tgm).
        #[arg(long)]
        model: PathBuf,
        /// Dataset CSV.
        #[arg(long)]
        input: PathBuf,
        /// Predictions CSV.
        #[arg(long)]
        output: PathBuf,
    },
    /// Frames → binary grids (CSV or PNG), with pictures of every stage.
    ///
    /// Without --input and --tree it runs on the bundled sample frame and tree and writes the
    /// stage pictures to ./trajguide-demo/.
    Preprocess {
        /// Colour tree JSON (one tree or {"colors": [...]}); default: the bundled sample tree.
        #[arg(long)]
        tree: Option<PathBuf>,
        /// Colour to follow: a name from the tree file, or `auto` (most line pixels, with
        /// hysteresis across frames). Default: the first colour.
        #[arg(long)]
        color: Option<String>,
        /// With --color auto: frames a new colour must lead before it is followed.
        #[arg(long, allow_hyphen_values = true, default_value_t = 3, value_parser = bounds::count::<u16>(1, 10_000))]
        switch_after: u16,
        #[command(flatten)]
        preprocess: PreprocessArgs,
        /// Frame file (.png, .jpg, .yuyv, .rgb, .bgr) or a directory of them; default: the
        /// bundled sample frame.
        #[arg(long)]
        input: Option<PathBuf>,
        /// Raw frame width in pixels.
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::count::<usize>(1, 16_384))]
        width: Option<usize>,
        /// Raw frame height in pixels.
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::count::<usize>(1, 16_384))]
        height: Option<usize>,
        /// Raw frame format (yuyv, rgb, bgr); default: from the file extension.
        #[arg(long)]
        format: Option<String>,
        /// Output: .csv (header p0,...,pN-1 and one row per frame) or .png (the grid, enlarged).
        #[arg(long)]
        output: Option<PathBuf>,
        /// Directory for stage pictures (frame, blur, HSV, mask, grid, overview).
        #[arg(long)]
        stages: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum ThresholdCommand {
    /// Learns a colour tree (CART, Gini, balanced classes) from survey images and masks
    /// (white = line), after the same region of interest, blur and HSV conversion the robot
    /// uses; prints the tree, the depth reached, and per split (train, held-out) pixel accuracy,
    /// precision, recall and IoU of line pixels and the 32x32 grid agreement.
    Train {
        /// Directory of survey images.
        #[arg(long)]
        images: PathBuf,
        /// Directory of masks (`<stem>_mask.png` or `<stem>.png`); may be the images directory.
        #[arg(long)]
        masks: PathBuf,
        /// Tree depth, 1 to 4, or `auto` (the shallowest whose held-out IoU is within 0.5
        /// points of the best).
        #[arg(long, default_value = "2", allow_hyphen_values = true)]
        max_depth: String,
        /// Held out at random: this share of the images (at least one).
        #[arg(long, allow_hyphen_values = true, default_value_t = 0.2, value_parser = bounds::open64())]
        holdout_fraction: f64,
        /// Seed of the held-out choice.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A separate held-out survey (images and masks); then all of --images trains.
        #[arg(long, conflicts_with_all = ["holdout_fraction", "seed"])]
        holdout: Option<PathBuf>,
        /// Region of interest, x,y,w,h in pixels (as `preprocess --roi`).
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::checked(trajguide_tools::pipeline::parse_roi))]
        roi: Option<String>,
        /// Colour name.
        #[arg(long, default_value = "line")]
        name: String,
        /// Blur kernel size the robot uses.
        #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::blur)]
        blur: usize,
        /// Binarisation threshold the robot uses (for the grid agreement).
        #[arg(long, default_value_t = 127, allow_hyphen_values = true)]
        binarize: u8,
        /// Non-line training samples per line sample, 1 to 100: 1 balances the classes (more
        /// recall), more favours precision; `auto` tries 1, 2, 4 and 8 and keeps the best
        /// held-out IoU.
        #[arg(long, allow_hyphen_values = true, default_value_t = threshold::DEFAULT_NEGATIVES_PER_LINE.to_string())]
        negatives_per_line: String,
        /// Add the tree to this set file (replacing a tree of the same name).
        #[arg(long)]
        append: Option<PathBuf>,
        /// Output JSON.
        #[arg(long)]
        output: PathBuf,
    },
    /// Scores an existing tree on a survey (images and masks, white = line): pixel accuracy,
    /// precision, recall and IoU of line pixels, and the 32x32 grid agreement, after the
    /// robot's region of interest, blur and threshold. Writes nothing.
    Score {
        /// Tree file (one tree, or a set with --name).
        #[arg(long)]
        tree: PathBuf,
        /// The tree's name in a set (`blue` also finds `sim_blue`).
        #[arg(long)]
        name: Option<String>,
        /// Directory of survey images.
        #[arg(long)]
        images: PathBuf,
        /// Directory of masks; the images directory when not given.
        #[arg(long)]
        masks: Option<PathBuf>,
        /// Region of interest, x,y,w,h in pixels (as `preprocess --roi`).
        #[arg(long, allow_hyphen_values = true, value_parser = bounds::checked(trajguide_tools::pipeline::parse_roi))]
        roi: Option<String>,
        /// Blur kernel size the robot uses.
        #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::blur)]
        blur: usize,
        /// Binarisation threshold the robot uses.
        #[arg(long, default_value_t = 127, allow_hyphen_values = true)]
        binarize: u8,
    },
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// On-policy data (DAgger): per round, drive the model on gentle, hard, figure-eight and
    /// S-curve tracks in randomised worlds (0.3-1.2 m/s, 6-30 fps), label every frame it saw
    /// with the ideal expert, add the rows to the demonstrations, retrain from scratch and
    /// convert; each round is scored on a small hard suite (unseen seeds).
    Dagger {
        /// Model driving the first round: mlp, cnn (shipped) or a .tgm file.
        #[arg(long, default_value = "mlp")]
        model: String,
        /// The demonstrations (dataset CSV, e.g. from `dataset synth`).
        #[arg(long)]
        data: PathBuf,
        /// Rounds.
        #[arg(long, allow_hyphen_values = true, default_value_t = 3, value_parser = bounds::count::<usize>(1, 50))]
        rounds: usize,
        /// Tracks driven per round.
        #[arg(long, allow_hyphen_values = true, default_value_t = 60, value_parser = bounds::count::<usize>(1, 10_000))]
        tracks: usize,
        /// Rows added per round.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20000, value_parser = bounds::count::<usize>(1, 10_000_000))]
        rows: usize,
        /// Seed of the first driven track (the suite scores on 30000..).
        #[arg(long, default_value_t = 20000)]
        seed: u64,
        /// Architecture retrained: mlp or cnn.
        #[arg(long, default_value = "mlp")]
        arch: String,
        /// Most training epochs per round.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
        epochs: usize,
        /// Stop after this many epochs without a better validation loss.
        #[arg(long, allow_hyphen_values = true, default_value_t = 4, value_parser = bounds::count::<usize>(1, 100_000))]
        patience: usize,
        /// Adam learning rate.
        #[arg(long, allow_hyphen_values = true, default_value_t = 3e-4, value_parser = bounds::positive64(1.0))]
        lr: f64,
        /// Seeds per cell of each round's score (0 skips it).
        #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::count::<usize>(0, 1000))]
        eval_tracks: usize,
        /// Output directory.
        #[arg(long)]
        output: PathBuf,
    },
    /// The expert drives generated tracks in varied conditions (light, camera tilt and height,
    /// frame rate, clutter, occlusion); every frame is preprocessed as on the robot and written
    /// with the expert's unit-length (linear, angular) command. Uses all cores.
    Synth {
        /// Generated tracks.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
        tracks: usize,
        /// Frames in all.
        #[arg(long, allow_hyphen_values = true, default_value_t = 2000, value_parser = bounds::count::<usize>(1, 10_000_000))]
        frames: usize,
        /// mixed, full or low.
        #[arg(long, default_value = "mixed")]
        light: String,
        /// Seed of tracks and conditions.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also write every row mirrored left-right with the angular velocity negated.
        #[arg(long)]
        mirror: bool,
        /// Tape colours, comma-separated, used in turn from track to track.
        #[arg(long, value_delimiter = ',', default_value = "yellow")]
        colors: Vec<String>,
        /// Colour tree used for every colour instead of the built-in hand-made ones.
        #[arg(long)]
        tree: Option<PathBuf>,
        /// Damaged tape, vignetting, camera mount and latency.
        #[command(flatten)]
        world: trajguide_tools::world::WorldArgs,
        /// Domain randomisation: also draw per track the speed (0.3-1.2 m/s), frame rate (6,
        /// 15, 30), vignetting, tape gaps, latency, camera mount and occluders, and make every
        /// third track hard:SEED.
        #[arg(long)]
        vary: bool,
        /// Output CSV.
        #[arg(long)]
        output: PathBuf,
    },
    /// Renders survey images with ground-truth line masks (white = line) for threshold training.
    /// Each image varies the floor, light, vignetting, noise and camera mount; every tenth has
    /// no tape in view (black mask).
    Survey {
        /// Tape colour: yellow, blue, red, green or black.
        #[arg(long, default_value = "yellow")]
        color: String,
        /// Number of images.
        #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
        count: usize,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The unvaried images of earlier versions: concrete, default noise, no vignetting,
        /// tape in every view.
        #[arg(long)]
        plain: bool,
        /// Light: mixed (gain 0.45-1), full (1) or low (0.45), as in `sim --light`.
        #[arg(long, default_value = "mixed")]
        light: String,
        /// No decoys: the clutter that would take the tape's hue gets random colours (for
        /// scoring a tree on colours other than the tape's own).
        #[arg(long)]
        no_decoys: bool,
        /// Output directory.
        #[arg(long)]
        output: PathBuf,
    },
}

fn run(cli: Cli) -> Result<String> {
    match cli.command {
        Command::Convert {
            input,
            output,
            precision,
            calibration,
            tree,
            preprocess,
        } => nn::convert(&nn::ConvertOptions {
            input,
            output,
            precision,
            calibration,
            tree,
            preprocess: preprocess.settings()?,
        }),
        Command::Inspect { model, path } => match model.or(path) {
            Some(m) => nn::inspect(&m),
            None => anyhow::bail!("inspect needs --model FILE"),
        },
        Command::Drive {
            robot,
            model,
            tree,
            dry_run,
            log,
        } => drive::run(&drive::DriveOptions {
            robot,
            model,
            tree,
            dry_run,
            log,
        }),
        Command::Capture {
            camera,
            output,
            count,
            every,
            fps,
        } => capture::run(&capture::CaptureOptions {
            camera,
            output,
            count,
            every,
            fps,
        }),
        Command::Record {
            robot,
            teleop,
            output,
            tree,
            bad_seconds,
        } => record::run(&record::RecordOptions {
            robot,
            teleop,
            output,
            tree,
            bad_seconds,
        }),
        Command::Demo {
            track,
            controller,
            output,
        } => {
            // Everything is checked before the directory is made.
            trajguide_tools::paths::output_dir(&output)?;
            sim::track(&track)?;
            sim::Controller::parse(&controller)?;
            trajguide_tools::paths::create_output_dir(&output)?;
            let c = suite::condition("low+occlusion")?;
            let text = sim::run(&sim::SimOptions {
                track: track.clone(),
                controller,
                tree: None,
                light: "low".into(),
                fps: 6.0,
                speed: 0.5,
                laps: 1,
                seconds: 120.0,
                seed: 1,
                clutter: c.clutter,
                occlusion: c.occlusion,
                world: Default::default(),
                color: "yellow".into(),
                report: Some(output.join("report.json")),
                plot: Some(output.join("run.png")),
                frames: None,
                preprocess: PreprocessArgs::default(),
                config: None,
            })?;
            Ok(format!(
                "demo: low light, {} objects across the tape, {track}\n{text}wrote {} and {}\n",
                c.occlusion,
                output.join("run.png").display(),
                output.join("report.json").display()
            ))
        }
        Command::Eval {
            model,
            data,
            plot,
            plot_rows,
            test_split,
            seed,
        } => eval::run(&eval::EvalOptions {
            model,
            data,
            plot,
            plot_rows,
            test_split: test_split
                .as_deref()
                .map(train::parse_split)
                .transpose()?
                .map(|s| (s, seed)),
        }),
        Command::Suite {
            tracks,
            first_seed,
            kinds,
            speeds,
            controllers,
            conditions,
            world,
            report,
            colors,
            tree,
            preprocess,
            config,
        } => suite::run(&suite::SuiteOptions {
            tracks,
            first_seed,
            kinds,
            speeds: speeds
                .iter()
                .map(|s| suite::parse_speed(s))
                .collect::<Result<_>>()?,
            controllers,
            conditions,
            world,
            report,
            colors,
            tree,
            preprocess,
            config,
        }),
        Command::Train {
            arch,
            data,
            epochs,
            batch,
            lr,
            seed,
            mirror,
            split,
            patience,
            max_rows,
            output,
            resume,
        } => train::run(&train::Options {
            arch: train::parse_arch(&arch)?,
            data,
            epochs,
            batch,
            lr,
            seed,
            mirror,
            split: train::parse_split(&split)?,
            patience,
            max_rows,
            output,
            resume,
        }),
        Command::Transfer {
            colors,
            survey,
            holdout,
            seed,
            holdout_seed,
            tracks,
            first_seed,
            controllers,
            conditions,
            config,
            output,
        } => transfer::run(&transfer::TransferOptions {
            colors,
            survey,
            holdout,
            seed,
            holdout_seed,
            suite: suite::SuiteOptions {
                tracks,
                first_seed,
                controllers,
                conditions,
                config,
                ..suite::SuiteOptions::default()
            },
            output,
        }),
        Command::Threshold(ThresholdCommand::Train {
            images,
            masks,
            max_depth,
            holdout_fraction,
            seed,
            holdout,
            roi,
            name,
            blur,
            binarize,
            negatives_per_line,
            append,
            output,
        }) => threshold::train(&threshold::TrainOptions {
            images,
            masks,
            holdout: match holdout {
                Some(dir) => threshold::Holdout::Dir(dir),
                None => threshold::Holdout::Random {
                    fraction: holdout_fraction,
                    seed,
                },
            },
            max_depth: threshold::parse_depth(&max_depth)?,
            name,
            blur: preprocess::parse_blur(blur)?,
            binarize,
            roi: roi.as_deref().map(preprocess::parse_roi).transpose()?,
            append,
            output,
            negatives_per_line: threshold::parse_negatives(&negatives_per_line)?,
        }),
        Command::Threshold(ThresholdCommand::Score {
            tree,
            name,
            images,
            masks,
            roi,
            blur,
            binarize,
        }) => threshold::score(&threshold::ScoreOptions {
            tree,
            name,
            masks: masks.unwrap_or_else(|| images.clone()),
            images,
            blur: preprocess::parse_blur(blur)?,
            binarize,
            roi: roi.as_deref().map(preprocess::parse_roi).transpose()?,
        })
        .map(|(_, text)| text),
        Command::Dataset(DatasetCommand::Survey {
            color,
            count,
            seed,
            plain,
            light,
            no_decoys,
            output,
        }) => dataset::survey(&dataset::SurveyOptions {
            color,
            count,
            seed,
            plain,
            light,
            no_decoys,
            output,
        }),
        Command::Dataset(DatasetCommand::Dagger {
            model,
            data,
            rounds,
            tracks,
            rows,
            seed,
            arch,
            epochs,
            patience,
            lr,
            eval_tracks,
            output,
        }) => dagger::run(&dagger::DaggerOptions {
            model,
            data,
            rounds,
            tracks,
            rows,
            seed,
            arch: train::parse_arch(&arch)?,
            epochs,
            patience,
            lr,
            eval_tracks,
            output,
        }),
        Command::Dataset(DatasetCommand::Synth {
            tracks,
            frames,
            light,
            seed,
            mirror,
            colors,
            tree,
            world,
            vary,
            output,
        }) => dataset::synth(&dataset::SynthOptions {
            tracks,
            frames,
            light,
            seed,
            mirror,
            colors,
            tree,
            world,
            vary,
            output,
        }),
        Command::Sim {
            track,
            controller,
            tree,
            light,
            fps,
            speed,
            laps,
            seconds,
            seed,
            clutter,
            occlusion,
            world,
            color,
            report,
            plot,
            frames,
            preprocess,
            config,
        } => sim::run(&sim::SimOptions {
            track,
            controller,
            tree,
            light,
            fps,
            speed,
            laps,
            seconds,
            seed,
            clutter,
            occlusion,
            world,
            color,
            report,
            plot,
            frames,
            preprocess,
            config,
        }),
        Command::Infer {
            model,
            input,
            output,
        } => nn::infer(&model, &input, &output),
        Command::Preprocess {
            tree,
            color,
            switch_after,
            preprocess,
            input,
            width,
            height,
            format,
            output,
            stages,
        } => {
            let config = preprocess.config()?;
            let format = format
                .as_deref()
                .map(preprocess::parse_format)
                .transpose()?;
            let raw = match (width, height) {
                (Some(width), Some(height)) => Some(RawSpec {
                    width,
                    height,
                    format,
                }),
                (None, None) => None,
                _ => anyhow::bail!("--width and --height go together"),
            };
            let demo = input.is_none() && tree.is_none();
            let stages = stages.or_else(|| demo.then(|| PathBuf::from("trajguide-demo")));
            preprocess::run(&preprocess::Options {
                tree,
                color,
                switch_after,
                config,
                input,
                raw,
                output,
                stages,
            })
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    // One process, one command: an output may never be one of its inputs.
    trajguide_tools::paths::track_inputs();
    if matches!(
        cli.command,
        Command::Train { .. } | Command::Dataset(DatasetCommand::Dagger { .. })
    ) {
        // SAFETY: no thread has started yet.
        unsafe { trajguide_tools::train::prepare_process() };
    }
    match run(cli).and_then(|text| output::stdout(&text)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if output::is_stdout_closed(&e) => ExitCode::from(141),
        Err(e) => {
            output::stderr(&format!("error: {}\n", one_line(&format!("{e:#}"))));
            ExitCode::FAILURE
        }
    }
}

/// Help and version as clap prints them; a usage error as one line naming the option, exit 2.
fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        output::stderr(&e.render().to_string());
        return ExitCode::from(2);
    }
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
        return match output::stdout(&e.render().to_string()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) if output::is_stdout_closed(&e) => ExitCode::from(141),
            Err(_) => ExitCode::FAILURE,
        };
    }
    let text = e.render().to_string();
    // Clap's message, without its usage and "For more information" lines.
    let message: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect();
    let message = message.join(" ");
    let message = message.strip_prefix("error: ").unwrap_or(&message);
    output::stderr(&format!("error: {message}\n"));
    ExitCode::from(2)
}

/// An error message on one line: the causes of a chain may hold line breaks of their own.
fn one_line(text: &str) -> String {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}
