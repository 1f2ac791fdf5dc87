//! `trajguide model convert|inspect|infer|eval`: model files in, checked `.tgm` files and
//! predictions out. The old top-level spellings (`trajguide convert`, ...) stay as aliases.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use trajguide_core::nn::format::Setting;
use trajguide_core::nn::{Model, fast, int8, naive};

pub mod eval;

use crate::assets;
use crate::convert::{self, ConvertOptions, Precision};
use crate::network::{Scratch, layer_table};
use crate::pipeline::PreprocessArgs;

/// What `trajguide model` does.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum ModelCommand {
    /// Converts a trained model (trajguide .safetensors, Keras .keras or .h5, or ONNX) into a
    /// `.tgm` model file, recording the preprocessing it was trained with; int8 is calibrated
    /// on dataset rows. The written model is checked: its fast engine against the naive one.
    Convert(ConvertArgs),
    /// Prints a model file's header, layers, parameters, sizes and preprocessing settings.
    Inspect(InspectArgs),
    /// Runs a model over a dataset CSV (p0..p1023 columns; extra columns ignored) and writes
    /// `linear,angular` per row, through the same core engine the firmware uses.
    Infer(InferArgs),
    /// Evaluates a model on a dataset CSV: MAE, RMSE and argmax agreement beside the paper's
    /// numbers; --plot draws predicted vs demonstrated velocity over the rows.
    Eval(eval::Args),
}

/// Runs a `model` subcommand.
pub fn run(c: &ModelCommand) -> Result<String> {
    match c {
        ModelCommand::Convert(a) => {
            let (tree, preprocess, notes) = a.preprocessing()?;
            let report = convert::convert(&ConvertOptions {
                input: a.input.clone(),
                output: a.output.clone(),
                precision: a.precision,
                calibration: a.calibration.clone(),
                tree,
                preprocess: preprocess.settings()?,
            })?;
            // Said once the model is written, so a refused conversion has one error line.
            for note in notes {
                crate::output::stderr(&format!("note: {note}\n"));
            }
            Ok(report)
        }
        ModelCommand::Inspect(a) => inspect(
            a.model
                .as_ref()
                .or(a.path.as_ref())
                .ok_or_else(|| anyhow::anyhow!("inspect needs --model FILE"))?,
        ),
        ModelCommand::Infer(a) => infer(&a.model, &a.input, &a.output),
        ModelCommand::Eval(a) => eval::run(a),
    }
}

/// Options of `trajguide model convert`.
#[derive(clap::Args, Clone, Debug)]
pub struct ConvertArgs {
    /// Source model file (.safetensors, .keras, .h5 or .onnx).
    #[arg(long)]
    pub input: PathBuf,
    /// Output model file (.tgm).
    #[arg(long)]
    pub output: PathBuf,
    /// Precision of the written model (i8 needs --calibration).
    #[arg(long, value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
    /// Dataset CSV for int8 calibration: activation ranges come from the first 80 % of its rows
    /// (at most 4,096 of them, spread evenly), the reported error from the last 20 %.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Colour tree the training data was made with (its name is recorded); default: the name
    /// a trajguide safetensors file recorded.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// The preprocessing of the training data (recorded; the robot must use the same).
    /// Default: what a trajguide safetensors file recorded from its data's
    /// `.preprocess.json`, else blur 5, binarize 127, grid 32x32, the whole frame.
    #[command(flatten)]
    pub preprocess: PreprocessOverrides,
}

/// `--blur`, `--binarize`, `--grid` and `--roi` of `model convert`: each overrides what the
/// source model recorded, with a note when it differs.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct PreprocessOverrides {
    /// Gaussian blur kernel size: 1 (none), 3, 5 or 7.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::blur)]
    pub blur: Option<usize>,
    /// A grid cell is 1 when its 8-bit area mean is greater than this.
    #[arg(long, allow_hyphen_values = true)]
    pub binarize: Option<u8>,
    /// Grid size, WxH.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::checked(crate::pipeline::parse_grid))]
    pub grid: Option<String>,
    /// Region of interest, x,y,w,h in pixels, or `full` for the whole frame.
    #[arg(long, allow_hyphen_values = true)]
    pub roi: Option<String>,
}

impl ConvertArgs {
    /// The tree name and preprocessing to record: the options given, over what the source
    /// recorded, over the defaults, and notes that say where they came from.
    fn preprocessing(&self) -> Result<(String, PreprocessArgs, Vec<String>)> {
        let is_safetensors = self
            .input
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
        let recorded = if is_safetensors && self.input.is_file() {
            let bytes = crate::paths::read(&self.input)?;
            crate::model::safetensors::recorded_preprocess(&bytes)
                .with_context(|| self.input.display().to_string())?
        } else {
            None
        };
        let mut notes = Vec::new();
        let mut args = match &recorded {
            Some(r) => {
                notes.push(format!(
                    "preprocessing as recorded in {}: {}",
                    self.input.display(),
                    r.describe()
                ));
                r.args()?
            }
            None => PreprocessArgs::default(),
        };
        let o = &self.preprocess;
        let mut overridden = Vec::new();
        if let Some(b) = o.blur.filter(|&b| b != args.blur) {
            overridden.push(format!("--blur {b} (was {})", args.blur));
            args.blur = b;
        }
        if let Some(t) = o.binarize.filter(|&t| t != args.binarize) {
            overridden.push(format!("--binarize {t} (was {})", args.binarize));
            args.binarize = t;
        }
        let parse_grid = crate::pipeline::parse_grid;
        if let Some(g) = o.grid.as_ref()
            && parse_grid(g)? != parse_grid(&args.grid)?
        {
            overridden.push(format!("--grid {g} (was {})", args.grid));
            args.grid = g.clone();
        }
        if let Some(r) = &o.roi {
            let parse = |r: Option<&str>| -> Result<_> {
                r.map(crate::pipeline::parse_roi)
                    .transpose()
                    .context("--roi")
            };
            let roi = (r != "full").then(|| r.clone());
            if parse(roi.as_deref())? != parse(args.roi.as_deref())? {
                let was = args.roi.as_deref().unwrap_or("full");
                overridden.push(format!("--roi {r} (was {was})"));
                args.roi = roi;
            }
        }
        let tree = match (&self.tree, &recorded) {
            (Some(p), _) => convert::tree_name(p)?,
            (None, Some(r)) => r.tree.clone(),
            (None, None) => String::new(),
        };
        if let Some(r) = recorded
            .as_ref()
            .filter(|r| r.tree != tree && self.tree.is_some())
        {
            overridden.push(format!("--tree {tree} (was {})", r.tree));
        }
        if recorded.is_some() && !overridden.is_empty() {
            notes.push(format!(
                "{} override what the model recorded",
                overridden.join(", ")
            ));
        }
        Ok((tree, args, notes))
    }
}

/// Options of `trajguide model inspect`.
#[derive(clap::Args, Clone, Debug)]
pub struct InspectArgs {
    /// Model file (.tgm) or a shipped model's name (mlp, mlp-f32, cnn, cnn-f32).
    #[arg(long, required_unless_present = "path", conflicts_with = "path")]
    pub model: Option<PathBuf>,
    /// The model, given without --model (as earlier versions took it).
    #[arg(value_name = "MODEL")]
    pub path: Option<PathBuf>,
}

/// Options of `trajguide model infer`.
#[derive(clap::Args, Clone, Debug)]
pub struct InferArgs {
    /// Model file (.tgm) or a shipped model's name (mlp, mlp-f32, cnn, cnn-f32).
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset CSV.
    #[arg(long)]
    pub input: PathBuf,
    /// Predictions CSV.
    #[arg(long)]
    pub output: PathBuf,
}

/// `trajguide model inspect`.
pub fn inspect(path: &Path) -> Result<String> {
    let bytes = assets::model_bytes(path)?;
    let m = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let p = m.preprocess();
    let mut s = String::new();
    let precision = if m.is_int8() { "int8" } else { "f32" };
    writeln!(
        s,
        "{}: trajguide model, format version {}, {precision}",
        path.display(),
        trajguide_core::nn::format::VERSION
    )?;
    writeln!(
        s,
        "  inputs {}, outputs {}, {} layers, {} parameters",
        m.inputs(),
        m.outputs(),
        m.layers().len(),
        m.parameters()
    )?;
    let mut roi = String::new();
    Setting::Roi.write_value(&p, &mut roi)?;
    writeln!(
        s,
        "  preprocessing (checked): grid {}x{}, blur {}, binarize {}, region {roi}",
        p.grid_width, p.grid_height, p.blur, p.threshold,
    )?;
    writeln!(
        s,
        "  colour tree (for information; any tree may be used): \"{}\"",
        m.tree()
    )?;
    writeln!(s, "  provenance: {}", m.provenance())?;
    let (fast, naive_bytes) = if m.is_int8() {
        (int8::scratch_len(&m), int8::naive_scratch_len(&m))
    } else {
        (fast::scratch_len(&m), 4 * naive::scratch_len(&m))
    };
    let fast = fast
        .map(|n| format!("{} bytes", 4 * n))
        .unwrap_or_else(|e| e.to_string());
    writeln!(
        s,
        "  flash {} bytes; scratch: fast engine {fast}, naive engine {naive_bytes} bytes",
        m.file_len()
    )?;
    s.push_str(&layer_table(&m));
    Ok(s)
}

/// `trajguide model infer`: dataset CSV in, `linear,angular` CSV out.
pub fn infer(model_path: &Path, input: &Path, output: &Path) -> Result<String> {
    let bytes = assets::model_bytes(model_path)?;
    let m = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
    let (grids, frames) = crate::data::read_grids(input, m.inputs())?;
    crate::paths::output(output)?;
    let mut scratch = Scratch::for_model(&m)?;
    let mut engine = scratch.network(&m)?;
    let mut out_csv = String::from(if frames.is_some() {
        "linear,angular,frame\n"
    } else {
        "linear,angular\n"
    });
    let mut y = vec![0f32; m.outputs()];
    let bar = crate::progress::bar(grids.len() as u64, "infer");
    for (i, g) in grids.iter().enumerate() {
        engine.run(g, &mut y)?;
        write!(out_csv, "{},{}", y[0], y.get(1).copied().unwrap_or(0.0))?;
        if let Some(f) = &frames {
            write!(out_csv, ",{}", f[i])?;
        }
        out_csv.push('\n');
        bar.inc(1);
    }
    bar.finish_and_clear();
    crate::atomic::write(output, out_csv.as_bytes())?;
    Ok(format!("{} rows -> {}\n", grids.len(), output.display()))
}
