//! The preprocessing settings every command that makes or reads grids shares (`--blur`,
//! `--binarize`, `--grid`, `--roi`), and the check of a model against them.
//!
//! A model file records the grid size, blur, binarisation threshold and region of interest it
//! was trained with; a pipeline that differs in any of them is refused, with both values and
//! the option that fixes it. The colour tree is only recorded: a tree is the per-colour
//! adapter, so following another tape colour with a newly learned tree is expected, and only
//! gets a note (`docs/models.md`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::nn::format::{PreprocessSettings, Setting};
use trajguide_core::nn::{Model, NnError};
use trajguide_core::preprocess::{Blur, MAX_GRID_SIDE, Roi};
use trajguide_core::{Config, Frame, Grid, PixelFormat, Preprocessor, TreeSet};

/// Widest frame the CLI accepts.
pub const MAX_WIDTH: usize = 4096;

/// `--blur`, `--binarize`, `--grid` and `--roi`.
#[derive(clap::Args, Clone, Debug)]
pub struct PreprocessArgs {
    /// Gaussian blur kernel size: 1 (none), 3, 5 or 7.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = crate::bounds::blur)]
    pub blur: usize,
    /// A grid cell is 1 when its 8-bit area mean is greater than this.
    #[arg(long, default_value_t = 127, allow_hyphen_values = true)]
    pub binarize: u8,
    /// Grid size, WxH.
    #[arg(long, allow_hyphen_values = true, default_value = "32x32", value_parser = crate::bounds::checked(parse_grid))]
    pub grid: String,
    /// Region of interest, x,y,w,h in pixels (default: the whole frame).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::checked(parse_roi))]
    pub roi: Option<String>,
}

impl Default for PreprocessArgs {
    fn default() -> Self {
        PreprocessArgs {
            blur: 5,
            binarize: 127,
            grid: "32x32".into(),
            roi: None,
        }
    }
}

impl PreprocessArgs {
    /// The pipeline configuration these options ask for.
    pub fn config(&self) -> Result<Config> {
        let (w, h) = parse_grid(&self.grid)?;
        Ok(Config::new()
            .with_blur(parse_blur(self.blur)?)
            .with_threshold(self.binarize)
            .with_grid(w, h)
            .with_roi(self.roi.as_deref().map(parse_roi).transpose()?))
    }

    /// The settings to record in a model file.
    pub fn settings(&self) -> Result<PreprocessSettings> {
        let settings = PreprocessSettings::of(&self.config()?);
        if let Some(r) = settings.roi
            && [r.x, r.y, r.width, r.height]
                .iter()
                .any(|&v| v > u16::MAX as usize)
        {
            bail!(
                "region {} does not fit a model file (at most 65535 per value)",
                self.roi.as_deref().unwrap_or("")
            );
        }
        Ok(settings)
    }
}

/// Refuses a region of interest that does not fit a `width` x `height` frame.
pub fn check_roi_fits(config: &Config, width: usize, height: usize) -> Result<()> {
    if let Some(r) = config.roi
        && (r.x.saturating_add(r.width) > width || r.y.saturating_add(r.height) > height)
    {
        bail!(
            "--roi {},{},{},{} does not fit the {width}x{height} frame",
            r.x,
            r.y,
            r.width,
            r.height
        );
    }
    Ok(())
}

/// Parses `x,y,w,h` (pixels, width and height at least 1).
pub fn parse_roi(s: &str) -> Result<Roi> {
    let bad = || format!("region `{s}` is not x,y,w,h in pixels");
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(bad)?;
    match v[..] {
        [x, y, width, height] if width > 0 && height > 0 => Ok(Roi {
            x,
            y,
            width,
            height,
        }),
        [_, _, _, _] => bail!("region `{s}` is empty: width and height must be at least 1"),
        _ => bail!(bad()),
    }
}

/// Parses a blur kernel size.
pub fn parse_blur(k: usize) -> Result<Blur> {
    Blur::from_size(k).with_context(|| format!("blur size {k} is not one of 1, 3, 5, 7"))
}

/// Parses `WxH` (each 1..=64).
pub fn parse_grid(s: &str) -> Result<(usize, usize)> {
    let bad = || format!("grid `{s}` is not WxH (e.g. 32x32)");
    let (w, h) = s.split_once(['x', 'X']).with_context(bad)?;
    let (w, h): (usize, usize) = (
        w.trim().parse().with_context(bad)?,
        h.trim().parse().with_context(bad)?,
    );
    if !(1..=MAX_GRID_SIDE).contains(&w) || !(1..=MAX_GRID_SIDE).contains(&h) {
        bail!("grid `{s}` must be between 1x1 and {MAX_GRID_SIDE}x{MAX_GRID_SIDE}");
    }
    Ok((w, h))
}

/// The option that sets `setting`.
fn option(setting: Setting) -> &'static str {
    match setting {
        Setting::Grid => "--grid",
        Setting::Blur => "--blur",
        Setting::Threshold => "--binarize",
        Setting::Roi => "--roi",
    }
}

/// Checks `model` against the pipeline's `config`: a mismatch is an error naming both values
/// and the option to change; a tree other than the one the model was trained with gives the
/// note returned (`None` when they agree or the model records no tree).
pub fn check_model(model: &Model<'_>, config: &Config, tree: &str) -> Result<Option<String>> {
    if let Err(e) = model.check_preprocess(config) {
        let NnError::PreprocessMismatch {
            setting, model: m, ..
        } = e
        else {
            bail!("model: {e}");
        };
        let mut value = String::new();
        setting
            .write_value(&m, &mut value)
            .expect("writing to a String cannot fail");
        let fix = match (setting, m.roi) {
            (Setting::Roi, None) => "drop --roi".to_owned(),
            _ => format!("run with {} {value}", option(setting)),
        };
        bail!("model: {e}; {fix}, or retrain the model");
    }
    Ok((!model.tree().is_empty() && model.tree() != tree).then(|| {
        format!(
            "note: the model was trained with colour tree `{}`; following `{tree}` (a tree is \
             the per-colour adapter, so this is expected for another tape colour)",
            model.tree()
        )
    }))
}

/// The pipeline configuration a model records it was trained with
/// ([`Model::preprocess`]).
pub fn config_of(settings: &PreprocessSettings) -> Result<Config> {
    Ok(Config::new()
        .with_blur(parse_blur(usize::from(settings.blur))?)
        .with_threshold(settings.threshold)
        .with_grid(
            usize::from(settings.grid_width),
            usize::from(settings.grid_height),
        )
        .with_roi(settings.roi))
}

/// The grid of a rendered RGB frame through the robot's preprocessing and the first tree.
pub fn grid_of(
    pre: &mut Preprocessor<640, 1, 5>,
    rgb: &[u8],
    (w, h): (usize, usize),
    trees: &TreeSet,
    config: &Config,
) -> Option<Grid> {
    let frame = Frame::new(rgb, w, h, PixelFormat::Rgb888).ok()?;
    let out = pre.process(&frame, &trees.trees()[..1], config).ok()?;
    out.grid(0).copied()
}

/// How a dataset's grids were made, recorded beside its CSV as `NAME.preprocess.json`
/// (`docs/dataset.md`): `preprocess` writes it, `train` carries it into the model's metadata,
/// and `model convert` reads it from there, so the settings are typed once.
#[derive(serde::Serialize, serde::Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Recorded {
    /// The colour tree's name.
    pub tree: String,
    /// Gaussian kernel size.
    pub blur: usize,
    /// Binarisation threshold.
    pub binarize: u8,
    /// Grid size, `WxH`.
    pub grid: String,
    /// Region of interest, `x,y,w,h`, or `None` for the whole frame.
    pub roi: Option<String>,
}

impl Recorded {
    /// The record of `config` with the tree named `tree`.
    pub fn of(config: &Config, tree: &str) -> Recorded {
        Recorded {
            tree: tree.to_owned(),
            blur: config.blur.size(),
            binarize: config.threshold,
            grid: format!("{}x{}", config.grid_width, config.grid_height),
            roi: config
                .roi
                .map(|r| format!("{},{},{},{}", r.x, r.y, r.width, r.height)),
        }
    }

    /// The options that make the same grids (checked as the command line checks them).
    pub fn args(&self) -> Result<PreprocessArgs> {
        let a = PreprocessArgs {
            blur: self.blur,
            binarize: self.binarize,
            grid: self.grid.clone(),
            roi: self.roi.clone(),
        };
        a.config()?;
        Ok(a)
    }

    /// Where the record of dataset `csv` lives: `NAME.preprocess.json` beside it.
    pub fn beside(csv: &Path) -> PathBuf {
        csv.with_extension("preprocess.json")
    }

    /// Checks, before a long run, that the record of dataset `csv` may be written beside it
    /// ([`crate::paths::output`]), so the run does not end in an error after its data.
    pub fn check_beside(csv: &Path) -> Result<()> {
        crate::paths::output(&Recorded::beside(csv))
    }

    /// Writes the record of dataset `csv` beside it.
    pub fn write_beside(&self, csv: &Path) -> Result<PathBuf> {
        let path = Recorded::beside(csv);
        let json = serde_json::to_string_pretty(self)? + "\n";
        crate::atomic::write(&path, json.as_bytes())?;
        Ok(path)
    }

    /// The record beside dataset `csv`, if there is one.
    pub fn read_beside(csv: &Path) -> Result<Option<(Recorded, PathBuf)>> {
        let path = Recorded::beside(csv);
        if !path.exists() {
            return Ok(None);
        }
        let text = crate::paths::read_to_string(&path)?;
        let r = Recorded::parse(&text).with_context(|| path.display().to_string())?;
        Ok(Some((r, path)))
    }

    /// Parses a record (the sidecar's JSON, or a model's `trajguide.preprocess` metadata).
    pub fn parse(json: &str) -> Result<Recorded> {
        let r: Recorded = serde_json::from_str(json).context("not a preprocessing record")?;
        r.args()?;
        Ok(r)
    }

    /// One line for the user: `tree "yellow", blur 5, binarize 127, grid 32x32`.
    pub fn describe(&self) -> String {
        let roi = self
            .roi
            .as_deref()
            .map(|r| format!(", roi {r}"))
            .unwrap_or_default();
        format!(
            "tree \"{}\", blur {}, binarize {}, grid {}{roi}",
            self.tree, self.blur, self.binarize, self.grid
        )
    }
}
