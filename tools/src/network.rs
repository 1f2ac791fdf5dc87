//! Running `.tgm` models in the tools: the fast engine of either precision, the naive
//! reference beside it, and the layer table printed by `convert` and `model inspect`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{LayerKind, Model, fast, int8, naive};
use trajguide_core::preprocess::Grid;

use crate::data;
use crate::model::{lower, safetensors};

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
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

/// Runs the naive reference engine of the model's precision.
pub fn naive_any(model: &Model<'_>, grid: &Grid, out: &mut [f32]) -> Result<()> {
    if model.is_int8() {
        let mut s = vec![0i8; int8::naive_scratch_len(model)];
        int8::run_naive(model, grid, &mut s, out).map_err(err)
    } else {
        let mut s = vec![0f32; naive::scratch_len(model)];
        naive::run(model, grid, &mut s, out).map_err(err)
    }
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
