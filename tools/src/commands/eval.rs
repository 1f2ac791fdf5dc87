//! `trajguide eval`: a model's MAE, RMSE and argmax agreement on a dataset, beside the paper's
//! numbers, and optionally the paper's "human vs network" picture.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{LayerKind, Model};
use trajguide_core::preprocess::Grid;

use super::nn::{AnyEngine, Scratch};
use crate::chart::{Chart, Series, line_chart, stack};
use crate::data;
use crate::metrics;
use crate::model::{lower, safetensors};

/// Options of `trajguide eval`.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// `.tgm` or trajguide `.safetensors` model.
    pub model: PathBuf,
    /// Dataset CSV.
    pub data: PathBuf,
    /// Picture of predicted vs demonstrated velocities.
    pub plot: Option<PathBuf>,
    /// Rows shown in the picture (from the first).
    pub plot_rows: usize,
    /// Evaluate only the test part of this train/test/validation split (with `seed`), the rows
    /// `trajguide train` held out with the same split and seed.
    pub test_split: Option<([u32; 3], u64)>,
}

/// The model file's bytes as a `.tgm` (a safetensors model is converted to f32 in memory).
pub fn load_model(path: &Path) -> Result<Vec<u8>> {
    let ext = path.extension().and_then(|e| e.to_str());
    if !matches!(ext, Some("tgm" | "safetensors")) {
        bail!("{}: expected a .tgm or .safetensors model", path.display());
    }
    let bytes = crate::paths::read(path)?;
    match ext {
        Some("tgm") => Ok(bytes),
        _ => {
            let source = safetensors::read(&bytes).with_context(|| path.display().to_string())?;
            let layers = lower::lower(&source).with_context(|| path.display().to_string())?;
            // A safetensors file records no preprocessing: the defaults, as `train` uses.
            let settings = PreprocessSettings::of(&trajguide_core::Config::new());
            lower::encode(&layers, source.inputs, settings, "", "eval")
        }
    }
}

/// `mlp`, `cnn` or `other`, from the layer structure.
pub fn arch_of(model: &Model<'_>) -> &'static str {
    let layers = model.layers();
    if layers
        .iter()
        .any(|l| matches!(l.kind, LayerKind::Conv1d { .. }))
    {
        "cnn"
    } else if matches!(
        layers.first().map(|l| l.kind),
        Some(LayerKind::Dense {
            inputs: 1024,
            outputs: 300
        })
    ) {
        "mlp"
    } else {
        "other"
    }
}

/// Predictions of `model` for every row.
pub fn predict(model: &Model<'_>, rows: &data::Rows) -> Result<Vec<[f32; 2]>> {
    let mut scratch = Scratch::for_model(model)?;
    let mut engine = AnyEngine::new(model, &mut scratch)?;
    let mut out = Vec::with_capacity(rows.len());
    let mut y = [0f32; 2];
    let height = rows.inputs / rows.width;
    for i in 0..rows.len() {
        let mut grid = Grid::new(rows.width, height);
        for (k, &b) in rows.row(i).iter().enumerate() {
            grid.set_bit(k, b == 1);
        }
        engine.run(&grid, &mut y)?;
        out.push(y);
    }
    Ok(out)
}

/// Predicted vs demonstrated linear and angular velocity over the rows.
pub fn plot(pred: &[[f32; 2]], target: &[[f32; 2]], title: &str) -> image::RgbImage {
    let mut charts = Vec::new();
    for (k, name) in [(0, "linear"), (1, "angular")] {
        let demo: Vec<(f32, f32)> = target
            .iter()
            .enumerate()
            .map(|(i, t)| (i as f32, t[k]))
            .collect();
        let net: Vec<(f32, f32)> = pred
            .iter()
            .enumerate()
            .map(|(i, p)| (i as f32, p[k]))
            .collect();
        let t = format!("{title}: {name} velocity (unit-length direction)");
        charts.push(line_chart(
            &Chart {
                title: &t,
                x_label: "row",
                y_label: name,
                series: &[
                    Series {
                        label: "demonstrated",
                        colour: [60, 60, 60],
                        points: &demo,
                    },
                    Series {
                        label: "network",
                        colour: [214, 39, 40],
                        points: &net,
                    },
                ],
                log_y: false,
            },
            900,
            300,
        ));
    }
    stack(&charts)
}

/// Runs the command.
pub fn run(o: &EvalOptions) -> Result<String> {
    let bytes = load_model(&o.model)?;
    let model = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", o.model.display()))?;
    let mut rows = data::read(&o.data, model.inputs())?;
    if let Some((split, seed)) = o.test_split {
        rows = rows.split(split, seed)?.1;
    }
    if rows.is_empty() {
        bail!("{}: no rows to evaluate", o.data.display());
    }
    if let Some(p) = &o.plot {
        crate::paths::output(p)?;
    }
    let pred = predict(&model, &rows)?;
    let m = metrics::compute(&pred, &rows.targets);
    let arch = arch_of(&model);
    let mut s = String::new();
    writeln!(
        s,
        "{} ({arch}, {}) on {} ({} rows{}):",
        o.model.display(),
        if model.is_int8() { "int8" } else { "f32" },
        o.data.display(),
        rows.len(),
        skipped_text(&rows)
    )?;
    s.push_str(&metrics::table(arch, &m));
    if let Some(p) = &o.plot {
        let n = o.plot_rows.min(rows.len());
        let name = o
            .model
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        crate::pictures::save_png(&plot(&pred[..n], &rows.targets[..n], &name), p)?;
        writeln!(s, "wrote {} (first {n} rows)", p.display())?;
    }
    Ok(s)
}

/// How many rows reading skipped and why, for the headline (empty when none).
fn skipped_text(rows: &crate::data::Rows) -> String {
    let mut s = String::new();
    if rows.dropped > 0 {
        s.push_str(&format!(", {} without a direction skipped", rows.dropped));
    }
    if rows.soft_deleted > 0 {
        s.push_str(&format!(", {} marked bad skipped", rows.soft_deleted));
    }
    s
}
