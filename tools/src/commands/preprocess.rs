//! `trajguide preprocess`: frames → 32x32 grids, with pictures of every stage.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::preprocess::{Config, Grid};
use trajguide_core::tree::{ColorSelector, Follow, TreeSet};
use trajguide_core::{PixelFormat, Preprocessor};
use trajguide_hal_linux::files::{self, OwnedFrame, RawSpec};

use crate::{pictures, stages};

use crate::assets::{SAMPLE_FRAME, SAMPLE_TREE};
use crate::pipeline::MAX_WIDTH;

/// Options of `trajguide preprocess`, already parsed.
#[derive(Clone, Debug)]
pub struct Options {
    /// Tree file; `None` uses the bundled sample tree.
    pub tree: Option<PathBuf>,
    /// Colour to follow: a name, `auto`, or `None` for the first in the file.
    pub color: Option<String>,
    /// Frames that a new colour must lead before `auto` switches to it.
    pub switch_after: u16,
    /// Preprocessing settings.
    pub config: Config,
    /// Frame file or directory; `None` uses the bundled sample frame.
    pub input: Option<PathBuf>,
    /// Raw frame size and format.
    pub raw: Option<RawSpec>,
    /// `.csv` or `.png` output.
    pub output: Option<PathBuf>,
    /// Directory for stage pictures.
    pub stages: Option<PathBuf>,
    /// Print a single frame's grid as text.
    pub show: bool,
}

/// The pixel format of a raw frame file.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawFormat {
    /// YUYV 4:2:2, as the D415 sends it.
    #[value(alias = "yuyv422")]
    Yuyv,
    /// RGB, 3 bytes per pixel.
    Rgb,
    /// BGR, 3 bytes per pixel (OpenCV's order).
    Bgr,
}

impl From<RawFormat> for PixelFormat {
    fn from(f: RawFormat) -> PixelFormat {
        match f {
            RawFormat::Yuyv => PixelFormat::Yuyv422,
            RawFormat::Rgb => PixelFormat::Rgb888,
            RawFormat::Bgr => PixelFormat::Bgr888,
        }
    }
}

/// Options of `trajguide preprocess`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// Colour tree JSON (one tree or {"colors": [...]}); default: the bundled sample tree.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// Colour to follow: a name from the tree file, or `auto` (most line pixels, with
    /// hysteresis across frames). Default: the first colour.
    #[arg(long)]
    pub color: Option<String>,
    /// With --color auto: frames a new colour must lead before it is followed.
    #[arg(long, allow_hyphen_values = true, default_value_t = 3, value_parser = crate::bounds::count::<u16>(1, 10_000))]
    pub switch_after: u16,
    /// The robot's preprocessing.
    #[command(flatten)]
    pub preprocess: crate::pipeline::PreprocessArgs,
    /// Frame file (.png, .jpg, .yuyv, .rgb, .bgr) or a directory of them; default: the
    /// bundled sample frame.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Raw frame width in pixels.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::count::<usize>(1, 16_384))]
    pub width: Option<usize>,
    /// Raw frame height in pixels.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::count::<usize>(1, 16_384))]
    pub height: Option<usize>,
    /// Raw frame format; default: from the file extension.
    #[arg(long, value_enum, ignore_case = true)]
    pub format: Option<RawFormat>,
    /// Output: .csv (header p0,...,pN-1 and one row per frame) or .png (the grid, enlarged).
    #[arg(long)]
    pub output: Option<PathBuf>,
    /// Directory for stage pictures (frame, blur, HSV, mask, grid, overview).
    #[arg(long)]
    pub stages: Option<PathBuf>,
    /// Print a single frame's grid as text (`#` = line); the built-in sample always does.
    #[arg(long)]
    pub show: bool,
}

impl Args {
    /// The parsed options: without --input and --tree, the bundled sample frame and tree with
    /// the stage pictures in ./trajguide-demo/.
    pub fn options(&self) -> Result<Options> {
        let raw = match (self.width, self.height) {
            (Some(width), Some(height)) => Some(RawSpec {
                width,
                height,
                format: self.format.map(PixelFormat::from),
            }),
            (None, None) => None,
            _ => bail!("--width and --height go together"),
        };
        let demo = self.input.is_none() && self.tree.is_none();
        Ok(Options {
            tree: self.tree.clone(),
            color: self.color.clone(),
            switch_after: self.switch_after,
            config: self.preprocess.config()?,
            input: self.input.clone(),
            raw,
            output: self.output.clone(),
            stages: self
                .stages
                .clone()
                .or_else(|| demo.then(|| PathBuf::from("trajguide-demo"))),
            show: self.show || demo,
        })
    }
}

/// A grid as text, `#` for line cells.
pub fn grid_text(grid: &Grid) -> String {
    let mut s = String::new();
    for y in 0..grid.height() {
        for x in 0..grid.width() {
            s.push(if grid.get(x, y) { '#' } else { '.' });
        }
        s.push('\n');
    }
    s
}

/// The CSV header `p0,...,pN-1`.
pub fn csv_header(cells: usize) -> String {
    (0..cells)
        .map(|i| format!("p{i}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// The name written in the `frame` column for `path`: its file name, which must not contain
/// a comma, a quote or a line break (the CSV is not quoted; `docs/dataset.md`).
fn frame_name(path: Option<&Path>) -> Result<String> {
    let name = match path {
        Some(p) => p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .with_context(|| format!("{}: not a file name", p.display()))?,
        None => "sample.png".into(),
    };
    if name.contains([',', '"', '\n', '\r']) {
        bail!("frame file name `{name}` contains a comma, quote or line break; rename it");
    }
    Ok(name)
}

/// One CSV row of 0/1 values.
pub fn csv_row(grid: &Grid) -> String {
    let mut s = String::with_capacity(grid.len() * 2);
    for (i, b) in grid.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        s.push(if b { '1' } else { '0' });
    }
    s
}

fn load_trees(path: Option<&Path>) -> Result<TreeSet> {
    let (bytes, name) = match path {
        Some(p) => (crate::paths::read(p)?, p.display().to_string()),
        None => (SAMPLE_TREE.to_vec(), "bundled sample tree".into()),
    };
    TreeSet::from_json(&bytes).map_err(|e| anyhow::anyhow!("{name}: {e}"))
}

/// Runs the command; returns the text printed for a single frame (the grid) or a summary.
pub fn run(opts: &Options) -> Result<String> {
    let trees = load_trees(opts.tree.as_deref())?;
    let (follow, candidates): (Follow, Vec<usize>) = match opts.color.as_deref() {
        Some("auto") => (
            Follow::Auto {
                switch_after: opts.switch_after,
            },
            (0..trees.len()).collect(),
        ),
        Some(name) => {
            let (i, _) = trees.get(name).with_context(|| {
                let names: Vec<&str> = trees.trees().iter().map(|t| t.name()).collect();
                format!(
                    "no colour `{name}` in the tree file (it has: {})",
                    names.join(", ")
                )
            })?;
            (Follow::Index(0), vec![i])
        }
        None => (Follow::Index(0), vec![0]),
    };
    let selected: Vec<_> = candidates
        .iter()
        .map(|&i| trees.trees()[i].clone())
        .collect();

    if let Some(p) = &opts.input {
        crate::paths::input(p);
    }
    let inputs: Vec<(String, Option<PathBuf>)> = match &opts.input {
        None => vec![("sample".into(), None)],
        Some(p) if p.is_dir() => {
            let list = files::list(p)?;
            if list.is_empty() {
                bail!(
                    "{}: no frame files (.png, .jpg, .yuyv, .rgb, .bgr)",
                    p.display()
                );
            }
            list.into_iter().map(|f| (stem(&f), Some(f))).collect()
        }
        Some(p) => vec![(stem(p), Some(p.clone()))],
    };
    let output_kind = opts.output.as_deref().map(output_kind).transpose()?;
    if let Some(out) = &opts.output {
        crate::paths::output(out)?;
        if output_kind == Some(OutputKind::Csv) {
            crate::pipeline::Recorded::check_beside(out)?;
        }
    }
    if let Some(dir) = &opts.stages {
        crate::paths::output_dir(dir)?;
        if let Some(out) = &opts.output {
            crate::paths::distinct_outputs(&[("--output", out), ("--stages", dir)])?;
            crate::paths::outside_dir(out, dir, "--stages")?;
        }
    }
    if inputs.len() > 1 && output_kind == Some(OutputKind::Png) {
        bail!("a directory of frames needs a .csv output (one row per frame)");
    }

    let mut pre: Box<Preprocessor<MAX_WIDTH, 8>> = Box::default();
    let mut selector = ColorSelector::new(follow);
    let mut csv = csv_header(opts.config.grid_width * opts.config.grid_height);
    csv.push_str(",frame\n");
    let names = inputs
        .iter()
        .map(|(_, p)| frame_name(p.as_deref()))
        .collect::<Result<Vec<_>>>()?;
    let mut printed = String::new();
    let bar = crate::progress::bar(inputs.len() as u64, "preprocess");
    for ((name, path), file_name) in inputs.iter().zip(&names) {
        let frame = match path {
            Some(p) => files::load(p, opts.raw)?,
            None => files::decode(Path::new("sample.png"), SAMPLE_FRAME)?,
        };
        let shown = path
            .as_deref()
            .map_or("sample.png".into(), |p| p.display().to_string());
        crate::pipeline::check_roi_fits(&opts.config, frame.width, frame.height)
            .with_context(|| shown.clone())?;
        let view = frame.frame().map_err(|e| anyhow::anyhow!("{shown}: {e}"))?;
        let processed = pre
            .process(&view, &selected, &opts.config)
            .map_err(|e| anyhow::anyhow!("{shown}: {e}"))?;
        let counts: Vec<u32> = (0..processed.len())
            .map(|i| processed.line_pixels(i))
            .collect();
        let pick = selector.select(&counts);
        let grid = *processed.grid(pick).context("selected colour has a grid")?;
        let tree = &selected[pick];
        csv.push_str(&csv_row(&grid));
        csv.push(',');
        csv.push_str(file_name);
        csv.push('\n');
        if let Some(dir) = &opts.stages {
            write_stages(dir, name, &frame, tree, &opts.config, &grid)?;
        }
        if inputs.len() == 1 {
            writeln!(
                printed,
                "{name}: {}x{} {:?}, colour \"{}\", {} line pixels, {} of {} cells set",
                frame.width,
                frame.height,
                frame.format,
                tree.name(),
                counts[pick],
                grid.count_ones(),
                grid.len()
            )?;
            if opts.show {
                printed.push_str(&grid_text(&grid));
            }
            if let (Some(out), Some(OutputKind::Png)) = (&opts.output, output_kind) {
                pictures::save_png(&pictures::grid_image(&grid, 12), out)?;
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut sidecar = None;
    if let (Some(out), Some(OutputKind::Csv)) = (&opts.output, output_kind) {
        crate::atomic::write(out, csv.as_bytes())?;
        // With `--color auto` the record names the first candidate: the grids' trees differ.
        let record = crate::pipeline::Recorded::of(&opts.config, selected[0].name());
        sidecar = Some(record.write_beside(out)?);
    }
    if inputs.len() > 1 {
        writeln!(printed, "{} frames preprocessed", inputs.len())?;
    }
    if let Some(out) = &opts.output {
        writeln!(printed, "wrote {}", out.display())?;
    }
    if let Some(path) = sidecar {
        writeln!(
            printed,
            "wrote {} (how the grids were made)",
            path.display()
        )?;
    }
    if let Some(dir) = &opts.stages {
        writeln!(printed, "stage pictures in {}", dir.display())?;
    }
    Ok(printed)
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum OutputKind {
    Csv,
    Png,
}

fn output_kind(p: &Path) -> Result<OutputKind> {
    match p
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("csv") => Ok(OutputKind::Csv),
        Some("png") => Ok(OutputKind::Png),
        _ => bail!("{}: output must end in .csv or .png", p.display()),
    }
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frame".into())
}

fn write_stages(
    dir: &Path,
    name: &str,
    frame: &OwnedFrame,
    tree: &trajguide_core::Tree,
    config: &Config,
    fused: &Grid,
) -> Result<()> {
    crate::paths::create_output_dir(dir)?;
    let view = frame.frame().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    let s = stages::run(&view, tree, config);
    if s.grid != *fused {
        bail!(
            "{name}: internal error: the streaming pass and the stage-by-stage reference disagree"
        );
    }
    let save = |img: &image::RgbImage, stage: &str| {
        pictures::save_png(img, &dir.join(format!("{name}_{stage}.png")))
    };
    let rgb = pictures::stage_image(&s.rgb, false);
    let mask = pictures::stage_image(&s.mask, false);
    let grid = pictures::grid_image(&s.grid, 12);
    save(&rgb, "1_frame")?;
    save(&pictures::stage_image(&s.blurred, false), "2_blur")?;
    save(&pictures::stage_image(&s.hsv, true), "3_hsv")?;
    save(&mask, "4_mask")?;
    save(&grid, "5_grid")?;
    // The square grid picture is scaled to this height too: capped, so a tall frame cannot make
    // the overview quadratically large.
    let height = (s.rgb.height as u32).clamp(240, 960);
    save(
        &pictures::side_by_side(&[rgb, mask, grid], height),
        "overview",
    )
}
