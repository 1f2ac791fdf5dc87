//! A trained model (trajguide safetensors, Keras `.keras`/`.h5`, ONNX) converted into a
//! checked `.tgm` file: lowered, optionally quantised to int8 on calibration rows, and
//! verified fast against naive engine before it is written. The work of `trajguide model
//! convert` and of `dataset dagger`'s rounds.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::nn::Model;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::preprocess::Grid;

use crate::model::{lower, safetensors};
use crate::network::{Scratch, layer_table, naive_any};

/// The precision of a converted model.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit floats.
    #[default]
    F32,
    /// 8-bit integers (needs calibration rows).
    #[value(alias = "int8")]
    I8,
}

/// Options of a conversion (`trajguide model convert`, `dataset dagger`).
#[derive(Clone, Debug)]
pub struct ConvertOptions {
    /// Source model file.
    pub input: PathBuf,
    /// Output `.tgm`.
    pub output: PathBuf,
    /// f32 or i8.
    pub precision: Precision,
    /// Dataset CSV whose rows calibrate int8 activation ranges.
    pub calibration: Option<PathBuf>,
    /// The colour tree's name, recorded for information ([`tree_name`] of a tree file).
    pub tree: String,
    /// Preprocessing the model was trained with.
    pub preprocess: PreprocessSettings,
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// The name of the (first) tree of tree file `path`, as a model records it.
pub fn tree_name(path: &Path) -> Result<String> {
    let set = crate::assets::read_tree(path)?;
    let first = set
        .trees()
        .first()
        .with_context(|| format!("{}: the tree set is empty", path.display()))?;
    Ok(first.name().to_owned())
}

/// Largest difference `convert` accepts between the fast and the naive engine on its own
/// output model.
pub const SELF_CHECK_TOLERANCE: f32 = 1e-4;

/// Converts a source model; returns the report printed to the user.
pub fn convert(o: &ConvertOptions) -> Result<String> {
    let quantised = o.precision == Precision::I8;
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
    let (gw, gh) = (o.preprocess.grid_width, o.preprocess.grid_height);
    if gw as usize * gh as usize != source.inputs {
        bail!(
            "grid {gw}x{gh} has {} cells, but {} takes {} inputs; give the grid it was trained on",
            gw as usize * gh as usize,
            o.input.display(),
            source.inputs
        );
    }
    let tree = &o.tree;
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
    let f32_file = lower::encode(&layers, source.inputs, o.preprocess, tree, &provenance)?;
    let mut calibration_report = String::new();
    let file = if quantised {
        let path = o.calibration.as_deref().unwrap_or(Path::new(""));
        let grids = crate::data::read_grids(path, source.inputs)?.0;
        // Calibrate on 80 % of the rows, at most CALIBRATION_ROWS of them spread evenly;
        // report the error on the other 20 %.
        let cut = (grids.len() * 4 / 5).max(1).min(grids.len());
        let (all_fit, held) = grids.split_at(cut);
        let fit = spread(all_fit, CALIBRATION_ROWS);
        let q = crate::model::quantize::quantize(&layers, &f32_file, &fit)?;
        let file =
            crate::model::quantize::encode(&q, source.inputs, o.preprocess, tree, &provenance)?;
        let held = if held.is_empty() { &fit[..] } else { held };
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

/// The most rows int8 calibration measures activation ranges on. It runs the reference engine
/// (20 ms a row for the CNN), so 19,000 rows took over 13 minutes; ranges from 4,096 rows
/// spread over the file differ little from those of all of them, and TFLite's converter is
/// usually given a few hundred.
pub const CALIBRATION_ROWS: usize = 4096;

/// At most `most` of `rows`, evenly spread over them (all of them when there are fewer).
fn spread(rows: &[Grid], most: usize) -> Vec<Grid> {
    if rows.len() <= most {
        return rows.to_vec();
    }
    (0..most).map(|k| rows[k * rows.len() / most]).collect()
}

/// Mean |int8 - f32| over `grids`.
fn int8_error(f32_file: &[u8], int8_file: &[u8], grids: &[Grid]) -> Result<f64> {
    let (fm, qm) = (
        Model::parse(f32_file).map_err(err)?,
        Model::parse(int8_file).map_err(err)?,
    );
    let (mut fs, mut qs) = (Scratch::for_model(&fm)?, Scratch::for_model(&qm)?);
    let (mut fe, mut qe) = (fs.network(&fm)?, qs.network(&qm)?);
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
    let mut engine = scratch.network(model)?;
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
