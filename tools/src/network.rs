//! Running `.tgm` models in the tools: the core's [`Network`] with owned scratch, the naive
//! reference beside it, and the layer table printed by `convert` and `model inspect`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use trajguide_core::control::baseline::Baseline;
use trajguide_core::guide::{LABEL_SPEEDS, Steer, unit_direction};
use trajguide_core::hal::Instant;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{LayerKind, Model, Network, ScratchLen, int8, naive};
use trajguide_core::preprocess::Grid;

use crate::data;
use crate::model::{lower, safetensors};

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Owned scratch for a core [`Network`] (which borrows its scratch, as firmware gives it static
/// buffers).
#[derive(Default)]
pub struct Scratch {
    f: Vec<f32>,
    i: Vec<i32>,
}

impl Scratch {
    /// Scratch sized for `model`.
    pub fn for_model(model: &Model<'_>) -> Result<Scratch> {
        Ok(match Network::scratch_len(model).map_err(err)? {
            ScratchLen::F32(n) => Scratch {
                f: vec![0.0; n],
                ..Scratch::default()
            },
            ScratchLen::I32(n) => Scratch {
                i: vec![0; n],
                ..Scratch::default()
            },
        })
    }

    /// The fast engine of `model`'s precision, working in this scratch.
    pub fn network<'m, 's>(&'s mut self, model: &'m Model<'m>) -> Result<Network<'m, 's>> {
        Network::new(model, &mut self.f, &mut self.i).map_err(err)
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

/// A model by shipped name (`mlp`, `cnn`, ...) or file, as `.tgm` bytes (a safetensors model is
/// converted to f32 in memory).
pub fn load_model(path: &Path) -> Result<Vec<u8>> {
    if let Some(bytes) = path.to_str().and_then(crate::assets::shipped_model) {
        return Ok(bytes.to_vec());
    }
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
    let mut engine = scratch.network(model)?;
    let mut out = Vec::with_capacity(rows.len());
    let mut y = [0f32; 2];
    let height = rows.inputs / rows.width;
    for i in 0..rows.len() {
        let mut grid = Grid::new(rows.width, height);
        for (k, &b) in rows.row(i).iter().enumerate() {
            grid.set_bit(k, b == 1);
        }
        engine.run(&grid, &mut y).map_err(err)?;
        out.push(y);
    }
    Ok(out)
}

/// What steers on the robot (the baseline, or a network as the core steers with it),
/// remembering the grid it read and the network's raw outputs, for logs (`drive --log`,
/// `stream`).
pub struct Steering<'m, 's> {
    net: Option<Network<'m, 's>>,
    baseline: Baseline,
    /// The network's outputs for the last grid it ran on.
    raw: Option<[f32; 2]>,
    /// The last grid steered on (the line rule's output: what the network reads).
    grid: Option<Grid>,
}

impl<'m, 's> Steering<'m, 's> {
    /// A network steers.
    pub fn network(net: Network<'m, 's>) -> Self {
        Steering {
            net: Some(net),
            ..Steering::baseline()
        }
    }

    /// The PID baseline steers.
    pub fn baseline() -> Self {
        Steering {
            net: None,
            baseline: Baseline::default(),
            raw: None,
            grid: None,
        }
    }

    /// The network's outputs for the last grid it ran on, once.
    pub fn take_raw(&mut self) -> Option<[f32; 2]> {
        self.raw.take()
    }

    /// The last grid steered on (after the line rule), once.
    pub fn take_grid(&mut self) -> Option<Grid> {
        self.grid.take()
    }
}

impl Steer for Steering<'_, '_> {
    fn steer(&mut self, grid: &Grid, now: Instant) -> Option<(f32, f32)> {
        self.grid = Some(*grid);
        let Some(net) = &mut self.net else {
            return self.baseline.steer(grid, now);
        };
        // The core's network steering, keeping the outputs it steered from.
        let out = net.steering_output(grid);
        if out.is_some() {
            self.raw = out;
        }
        out.and_then(unit_direction)
    }

    fn reference(&self) -> Option<(f32, f32)> {
        self.net.as_ref().map(|_| LABEL_SPEEDS)
    }
}
