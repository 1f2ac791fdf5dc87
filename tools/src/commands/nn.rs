//! `trajguide convert`, `inspect` and `infer`: model files in, predictions out.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::{LayerKind, Model, fast, naive};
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
    /// Tree file whose (first) colour name is recorded.
    pub tree: Option<PathBuf>,
    /// Preprocessing the model was trained with.
    pub preprocess: PreprocessSettings,
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Converts a source model; returns the report printed to the user.
pub fn convert(o: &ConvertOptions) -> Result<String> {
    if o.precision != "f32" {
        bail!(
            "precision `{}`: only f32 conversion is implemented so far (int8 is pending)",
            o.precision
        );
    }
    let bytes =
        std::fs::read(&o.input).with_context(|| format!("cannot read {}", o.input.display()))?;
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
        "keras" | "h5" | "onnx" => bail!(
            "{}: reading .{ext} files is not implemented yet; export the weights in trajguide's \
             safetensors naming scheme (see `trajguide_tools::model::safetensors`)",
            o.input.display()
        ),
        _ => bail!(
            "{}: unknown model type (expected .safetensors, .keras, .h5 or .onnx)",
            o.input.display()
        ),
    };
    let tree = match &o.tree {
        Some(p) => {
            let b = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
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
    let file = lower::encode(&layers, source.inputs, o.preprocess, &tree, &provenance)?;
    let model = Model::parse(&file).map_err(err)?;
    let check = self_check(&model)?;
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
    writeln!(
        s,
        "fast vs naive engine on 32 random grids: max |difference| {check:.2e}"
    )?;
    writeln!(s, "wrote {} ({} bytes)", o.output.display(), file.len())?;
    Ok(s)
}

/// Max |fast - naive| over a few deterministic random grids.
fn self_check(model: &Model<'_>) -> Result<f32> {
    let mut scratch_n = vec![0f32; naive::scratch_len(model)];
    let mut scratch_f = vec![0f32; fast::scratch_len(model).map_err(err)?];
    let mut engine = fast::Engine::new(model, &mut scratch_f).map_err(err)?;
    let (mut a, mut b) = (vec![0f32; model.outputs()], vec![0f32; model.outputs()]);
    let mut seed = 0x9E37_79B9_u32;
    let mut worst = 0f32;
    let side = (model.inputs() as f64).sqrt() as usize;
    for k in 0..32 {
        let mut grid = Grid::new(side, model.inputs() / side.max(1));
        for i in 0..model.inputs() {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            grid.set_bit(i, seed % 100 < (k as u32 * 3) % 40);
        }
        naive::run(model, &grid, &mut scratch_n, &mut a).map_err(err)?;
        engine.run(&grid, &mut b).map_err(err)?;
        for (x, y) in a.iter().zip(&b) {
            worst = worst.max((x - y).abs());
        }
    }
    Ok(worst)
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
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

/// `trajguide inspect`.
pub fn inspect(path: &Path) -> Result<String> {
    let bytes = read_model(path)?;
    let m = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let p = m.preprocess();
    let mut s = String::new();
    writeln!(
        s,
        "{}: trajguide model, format version {}, f32",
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
    writeln!(
        s,
        "  preprocessing: grid {}x{}, blur {}, binarize {}, tree \"{}\"",
        p.grid_width,
        p.grid_height,
        p.blur,
        p.threshold,
        m.tree()
    )?;
    writeln!(s, "  provenance: {}", m.provenance())?;
    let fast = fast::scratch_len(&m)
        .map(|n| format!("{} bytes", 4 * n))
        .unwrap_or_else(|e| e.to_string());
    writeln!(
        s,
        "  flash {} bytes; scratch: fast engine {fast}, naive engine {} bytes",
        m.file_len(),
        4 * naive::scratch_len(&m)
    )?;
    s.push_str(&layer_table(&m));
    Ok(s)
}

/// `trajguide infer`: dataset CSV in, `linear,angular` CSV out.
pub fn infer(model_path: &Path, input: &Path, output: &Path) -> Result<String> {
    let bytes = read_model(model_path)?;
    let m = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
    let text = std::fs::read_to_string(input)
        .with_context(|| format!("cannot read {}", input.display()))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .with_context(|| format!("{}: empty file", input.display()))?;
    let n = m.inputs();
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.len() < n || (0..n).any(|i| cols[i] != format!("p{i}")) {
        bail!(
            "{}: header must start with p0,...,p{} for this model",
            input.display(),
            n - 1
        );
    }
    let p = m.preprocess();
    let side_w = if p.grid_width as usize * p.grid_height as usize == n {
        p.grid_width as usize
    } else {
        n
    };
    let mut scratch = vec![0f32; fast::scratch_len(&m).map_err(err)?];
    let mut engine = fast::Engine::new(&m, &mut scratch).map_err(err)?;
    let mut out_csv = String::from("linear,angular\n");
    let mut y = vec![0f32; m.outputs()];
    let rows: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
    let bar = crate::progress::bar(rows.len() as u64, "infer");
    for (r, line) in rows.iter().enumerate() {
        let mut grid = Grid::new(side_w, n / side_w);
        for (i, v) in line.split(',').take(n).enumerate() {
            match v.trim() {
                "0" => {}
                "1" => grid.set_bit(i, true),
                other => bail!(
                    "{}: row {}: p{i} is `{other}`, expected 0 or 1",
                    input.display(),
                    r + 1
                ),
            }
        }
        if line.split(',').count() < n {
            bail!(
                "{}: row {}: fewer than {n} pixel columns",
                input.display(),
                r + 1
            );
        }
        engine.run(&grid, &mut y).map_err(err)?;
        writeln!(out_csv, "{},{}", y[0], y.get(1).copied().unwrap_or(0.0))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    crate::atomic::write(output, out_csv.as_bytes())?;
    Ok(format!("{} rows -> {}\n", rows.len(), output.display()))
}
