//! `trajguide model eval`: a model's MAE, RMSE and argmax agreement on a dataset, beside the paper's
//! numbers, and optionally the paper's "human vs network" picture.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use trajguide_core::nn::Model;

use crate::chart::{Chart, Series, line_chart, stack};
use crate::network::{arch_of, load_model, predict};
use crate::{bounds, data, metrics, train};

/// Options of `trajguide model eval`.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// Model (.tgm, or .safetensors from `trajguide train`).
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset CSV.
    #[arg(long)]
    pub data: PathBuf,
    /// Picture of predicted vs demonstrated velocities (PNG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Rows drawn in the picture (from the first).
    #[arg(long, allow_hyphen_values = true, default_value_t = 600, value_parser = bounds::count::<usize>(1, 1_000_000))]
    pub plot_rows: usize,
    /// Only the test rows of this train/test/validation split (as `train --split`): the rows
    /// `trajguide train` held out with the same split and seed.
    #[arg(long, allow_hyphen_values = true, value_parser = bounds::parsed(train::parse_split))]
    pub test_split: Option<[u32; 3]>,
    /// Seed of that split (as `train --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also write the numbers as JSON (as `train` writes `.metrics.json`).
    #[arg(long)]
    pub json: Option<PathBuf>,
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
pub fn run(o: &Args) -> Result<String> {
    let bytes = load_model(&o.model)?;
    let model = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", o.model.display()))?;
    let mut rows = data::read(&o.data, model.inputs())?;
    if let Some(split) = o.test_split {
        rows = rows.split(split, o.seed)?.1;
    }
    if rows.is_empty() {
        bail!("{}: no rows to evaluate", o.data.display());
    }
    for p in o.plot.iter().chain(&o.json) {
        crate::paths::output(p)?;
    }
    let outputs: Vec<(&str, &std::path::Path)> = [("--plot", &o.plot), ("--json", &o.json)]
        .into_iter()
        .filter_map(|(flag, p)| Some((flag, p.as_deref()?)))
        .collect();
    crate::paths::distinct_outputs(&outputs)?;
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
    if let Some(p) = &o.json {
        let json = serde_json::json!({
            "model": o.model.display().to_string(),
            "arch": arch,
            "precision": if model.is_int8() { "int8" } else { "f32" },
            "data": o.data.display().to_string(),
            "test_split": o.test_split.map(|s| serde_json::json!({"split": s, "seed": o.seed})),
            "rows": {"evaluated": rows.len(), "dropped_zero_targets": rows.dropped,
                     "soft_deleted": rows.soft_deleted},
            "metrics": metrics::json(&m),
        });
        crate::atomic::write(p, serde_json::to_string_pretty(&json)?.as_bytes())?;
        writeln!(s, "wrote {}", p.display())?;
    }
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
