//! `trajguide convert`, `inspect` and `infer`: model files in, predictions out.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::nn::format::{PreprocessSettings, Setting};
use trajguide_core::nn::{LayerKind, Model, fast, int8, naive};
use trajguide_core::preprocess::Grid;

use crate::model::{lower, safetensors};

/// Options of `trajguide convert`.
#[derive(Clone, Debug)]
pub struct ConvertOptions {
    /// Source model file.
    pub input: PathBuf,
    /// Output `.tgm`.
    pub output: PathBuf,
    /// `f32` or `i8`.
    pub precision: String,
    /// Dataset CSV whose rows calibrate int8 activation ranges.
    pub calibration: Option<PathBuf>,
    /// Tree file whose (first) colour name is recorded.
    pub tree: Option<PathBuf>,
    /// Preprocessing the model was trained with.
    pub preprocess: PreprocessSettings,
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Largest difference `convert` accepts between the fast and the naive engine on its own
/// output model.
pub const SELF_CHECK_TOLERANCE: f32 = 1e-4;

/// Converts a source model; returns the report printed to the user.
pub fn convert(o: &ConvertOptions) -> Result<String> {
    let quantised = match o.precision.as_str() {
        "f32" => false,
        "i8" | "int8" => true,
        p => bail!("precision `{p}` is not one of f32, i8"),
    };
    if quantised && o.calibration.is_none() {
        bail!("--precision i8 needs --calibration DATA.csv (rows to measure activation ranges)");
    }
    let bytes = crate::paths::read(&o.input)?;
    if let Some(c) = &o.calibration {
        crate::paths::input(c);
    }
    crate::paths::output(&o.output)?;
    let ext = o
        .input
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let source = match ext.as_str() {
        "safetensors" => {
            safetensors::read(&bytes).with_context(|| o.input.display().to_string())?
        }
        "onnx" => {
            crate::model::onnx::read(&bytes).with_context(|| o.input.display().to_string())?
        }
        "keras" => crate::model::keras::read_keras(&bytes)
            .with_context(|| o.input.display().to_string())?,
        "h5" => {
            crate::model::keras::read_h5(&bytes).with_context(|| o.input.display().to_string())?
        }
        _ => bail!(
            "{}: unknown model type (expected .safetensors, .keras, .h5 or .onnx)",
            o.input.display()
        ),
    };
    let tree = match &o.tree {
        Some(p) => {
            let b = crate::paths::read(p)?;
            let set = trajguide_core::TreeSet::from_json(&b)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            set.trees()[0].name().to_owned()
        }
        None => String::new(),
    };
    let layers = lower::lower(&source).with_context(|| o.input.display().to_string())?;
    let name = o
        .input
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let provenance = format!(
        "source={name} source_crc32={:08x} converter=trajguide-tools {}",
        crc32fast::hash(&bytes),
        env!("CARGO_PKG_VERSION")
    );
    let f32_file = lower::encode(&layers, source.inputs, o.preprocess, &tree, &provenance)?;
    let mut calibration_report = String::new();
    let file = if quantised {
        let path = o.calibration.as_deref().unwrap_or(Path::new(""));
        let grids = read_grids(path, source.inputs)?;
        // Calibrate on 80 % of the rows; report the error on the other 20 %.
        let cut = (grids.len() * 4 / 5).max(1).min(grids.len());
        let (fit, held) = grids.split_at(cut);
        let q = crate::model::quantize::quantize(&layers, &f32_file, fit)?;
        let file =
            crate::model::quantize::encode(&q, source.inputs, o.preprocess, &tree, &provenance)?;
        let held = if held.is_empty() { fit } else { held };
        let err = int8_error(&f32_file, &file, held)?;
        writeln!(
            calibration_report,
            "int8 calibration on {} rows; mean |int8 - f32| on {} held-out rows: {err:.5}",
            fit.len(),
            held.len()
        )?;
        file
    } else {
        f32_file
    };
    let model = Model::parse(&file).map_err(err)?;
    let check = self_check(&model)?;
    // The engines differ only in summation order: far below this on any sound model.
    if check.is_nan() || check > SELF_CHECK_TOLERANCE {
        bail!(
            "{}: the fast and naive engines differ by {check:.2e} (more than \
             {SELF_CHECK_TOLERANCE:.0e}) on this model; nothing written",
            o.input.display()
        );
    }
    crate::atomic::write(&o.output, &file)?;
    let mut s = String::new();
    writeln!(
        s,
        "source {} ({} layers):",
        o.input.display(),
        source.layers.len()
    )?;
    s.push_str(&source.table());
    writeln!(
        s,
        "converted (BatchNorm folded, Dropout removed, linear maps fused):"
    )?;
    s.push_str(&layer_table(&model));
    s.push_str(&calibration_report);
    writeln!(
        s,
        "fast vs naive engine on 8 random grids: max |difference| {check:.2e}"
    )?;
    writeln!(s, "wrote {} ({} bytes)", o.output.display(), file.len())?;
    Ok(s)
}

/// Runs either precision's fast engine.
pub enum AnyEngine<'m, 's> {
    /// f32.
    F32(fast::Engine<'m, 's>),
    /// int8.
    Int8(int8::Engine<'m, 's>),
}

/// Scratch for [`AnyEngine`].
pub struct Scratch {
    f: Vec<f32>,
    i: Vec<i32>,
}

impl Scratch {
    /// Scratch sized for `model`.
    pub fn for_model(model: &Model<'_>) -> Result<Scratch> {
        Ok(if model.is_int8() {
            Scratch {
                f: vec![],
                i: vec![0; int8::scratch_len(model).map_err(err)?],
            }
        } else {
            Scratch {
                f: vec![0.0; fast::scratch_len(model).map_err(err)?],
                i: vec![],
            }
        })
    }
}

impl<'m, 's> AnyEngine<'m, 's> {
    /// The fast engine of the model's precision.
    pub fn new(model: &'m Model<'m>, scratch: &'s mut Scratch) -> Result<AnyEngine<'m, 's>> {
        Ok(if model.is_int8() {
            AnyEngine::Int8(int8::Engine::new(model, &mut scratch.i).map_err(err)?)
        } else {
            AnyEngine::F32(fast::Engine::new(model, &mut scratch.f).map_err(err)?)
        })
    }

    /// Runs it.
    pub fn run(&mut self, grid: &Grid, out: &mut [f32]) -> Result<()> {
        match self {
            AnyEngine::F32(e) => e.run(grid, out),
            AnyEngine::Int8(e) => e.run(grid, out),
        }
        .map_err(err)
    }
}

fn naive_any(model: &Model<'_>, grid: &Grid, out: &mut [f32]) -> Result<()> {
    if model.is_int8() {
        let mut s = vec![0i8; int8::naive_scratch_len(model)];
        int8::run_naive(model, grid, &mut s, out).map_err(err)
    } else {
        let mut s = vec![0f32; naive::scratch_len(model)];
        naive::run(model, grid, &mut s, out).map_err(err)
    }
}

/// Mean |int8 - f32| over `grids`.
fn int8_error(f32_file: &[u8], int8_file: &[u8], grids: &[Grid]) -> Result<f64> {
    let (fm, qm) = (
        Model::parse(f32_file).map_err(err)?,
        Model::parse(int8_file).map_err(err)?,
    );
    let (mut fs, mut qs) = (Scratch::for_model(&fm)?, Scratch::for_model(&qm)?);
    let (mut fe, mut qe) = (AnyEngine::new(&fm, &mut fs)?, AnyEngine::new(&qm, &mut qs)?);
    let (mut a, mut b) = (vec![0f32; fm.outputs()], vec![0f32; qm.outputs()]);
    let mut total = 0f64;
    for g in grids {
        fe.run(g, &mut a)?;
        qe.run(g, &mut b)?;
        total += a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs() as f64)
            .sum::<f64>();
    }
    Ok(total / (grids.len().max(1) * fm.outputs()) as f64)
}

/// Max |fast - naive| over a few deterministic random grids.
fn self_check(model: &Model<'_>) -> Result<f32> {
    let mut scratch = Scratch::for_model(model)?;
    let mut engine = AnyEngine::new(model, &mut scratch)?;
    let (mut a, mut b) = (vec![0f32; model.outputs()], vec![0f32; model.outputs()]);
    let mut seed = 0x9E37_79B9_u32;
    let mut worst = 0f32;
    let side = (model.inputs() as f64).sqrt() as usize;
    for k in 0..8 {
        let mut grid = Grid::new(side, model.inputs() / side.max(1));
        for i in 0..model.inputs() {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            grid.set_bit(i, seed % 100 < (k as u32 * 5) % 40);
        }
        naive_any(model, &grid, &mut a)?;
        engine.run(&grid, &mut b)?;
        for (x, y) in a.iter().zip(&b) {
            worst = worst.max((x - y).abs());
        }
    }
    Ok(worst)
}

/// The grids of a dataset CSV with `inputs` pixel columns (extra columns ignored).
pub fn read_grids(path: &Path, inputs: usize) -> Result<Vec<Grid>> {
    Ok(read_grids_and_frames(path, inputs)?.0)
}

/// [`read_grids`], with the `frame` column's values when the file has one.
pub fn read_grids_and_frames(
    path: &Path,
    inputs: usize,
) -> Result<(Vec<Grid>, Option<Vec<String>>)> {
    let text = crate::paths::read_to_string(path)?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.len() < inputs || (0..inputs).any(|i| cols[i] != format!("p{i}")) {
        bail!(
            "{}: header must start with p0,...,p{}",
            path.display(),
            inputs - 1
        );
    }
    let side = (inputs as f64).sqrt() as usize;
    let (gw, gh) = if side * side == inputs {
        (side, side)
    } else {
        (inputs.min(64), inputs.div_ceil(64))
    };
    let frame_column = cols.iter().position(|&c| c == "frame");
    let mut frames = Vec::new();
    let mut grids = Vec::new();
    for (r, line) in lines.filter(|l| !l.trim().is_empty()).enumerate() {
        if let Some(c) = frame_column {
            frames.push(line.split(',').nth(c).unwrap_or("").trim().to_owned());
        }
        let mut grid = Grid::new(gw, gh);
        let mut seen = 0;
        for (i, v) in line.split(',').take(inputs).enumerate() {
            match v.trim() {
                "0" => {}
                "1" => grid.set_bit(i, true),
                other => bail!(
                    "{}: row {}: p{i} is `{other}`, expected 0 or 1",
                    path.display(),
                    r + 1
                ),
            }
            seen += 1;
        }
        if seen < inputs {
            bail!(
                "{}: row {}: fewer than {inputs} pixel columns",
                path.display(),
                r + 1
            );
        }
        grids.push(grid);
    }
    if grids.is_empty() {
        bail!("{}: no data rows", path.display());
    }
    Ok((grids, frame_column.map(|_| frames)))
}

/// The layers of a parsed model with shapes and parameter counts.
pub fn layer_table(model: &Model<'_>) -> String {
    let mut s = String::new();
    for (i, l) in model.layers().iter().enumerate() {
        let kind = match l.kind {
            LayerKind::Dense { inputs, outputs } => format!("Dense {inputs} -> {outputs}"),
            LayerKind::Conv1d { kernel, filters } => format!("Conv1d {filters} x {kernel}"),
            LayerKind::MaxPoolRows { pool } => format!("MaxPoolRows {pool}"),
            LayerKind::Flatten => "Flatten".into(),
        };
        let act = format!("{:?}", l.activation).to_lowercase();
        writeln!(
            s,
            "  {i:>2} {kind:<24} {act:<9} {:>12} -> {:<12} {:>9}",
            format!("{:?}", l.input),
            format!("{:?}", l.output),
            l.parameters()
        )
        .ok();
    }
    writeln!(s, "  total parameters {:>61}", model.parameters()).ok();
    s
}

fn read_model(path: &Path) -> Result<Vec<u8>> {
    crate::paths::read(path)
}

/// `trajguide inspect`.
pub fn inspect(path: &Path) -> Result<String> {
    let bytes = read_model(path)?;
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

/// `trajguide infer`: dataset CSV in, `linear,angular` CSV out.
pub fn infer(model_path: &Path, input: &Path, output: &Path) -> Result<String> {
    let bytes = read_model(model_path)?;
    let m = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
    let (grids, frames) = read_grids_and_frames(input, m.inputs())?;
    crate::paths::output(output)?;
    let mut scratch = Scratch::for_model(&m)?;
    let mut engine = AnyEngine::new(&m, &mut scratch)?;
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
