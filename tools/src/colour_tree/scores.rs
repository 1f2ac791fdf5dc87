//! A survey loaded the way the robot sees it (region of interest, blur, HSV) with its masks,
//! and the pixel and grid scores of a tree on it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Value, json};
use trajguide_core::preprocess::{Config, Grid, Roi};
use trajguide_core::{Preprocessor, Tree};
use trajguide_hal_linux::files::{self, OwnedFrame};

use super::GRID;
use crate::stages;

/// One survey image cut to the region of interest: the frame, and per region pixel its blurred
/// HSV colour and its label.
pub(super) struct Labelled {
    pub(super) path: PathBuf,
    pub(super) frame: OwnedFrame,
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) hsv: Vec<[u8; 3]>,
    pub(super) truth: Vec<bool>,
}

impl Labelled {
    pub(super) fn load(image: &Path, mask_dir: &Path, config: &Config) -> Result<Labelled> {
        let mask_path = mask_for(mask_dir, image)?;
        let frame = files::load(image, None)?;
        let mask = files::load(&mask_path, None)?;
        if (frame.width, frame.height) != (mask.width, mask.height) {
            bail!(
                "{}: mask is {}x{}, but its image {} is {}x{}",
                mask_path.display(),
                mask.width,
                mask.height,
                image.display(),
                frame.width,
                frame.height
            );
        }
        let roi = config.roi.unwrap_or(Roi {
            x: 0,
            y: 0,
            width: frame.width,
            height: frame.height,
        });
        let inside = roi.width > 0
            && roi.height > 0
            && roi
                .x
                .checked_add(roi.width)
                .is_some_and(|e| e <= frame.width)
            && roi
                .y
                .checked_add(roi.height)
                .is_some_and(|e| e <= frame.height);
        if !inside {
            bail!(
                "{}: region {}x{} at ({}, {}) is empty or outside the {}x{} image",
                image.display(),
                roi.width,
                roi.height,
                roi.x,
                roi.y,
                frame.width,
                frame.height
            );
        }
        let k = config.blur.size();
        if roi.width < k || roi.height < k {
            bail!(
                "{}: a {}x{} image is smaller than the {k}x{k} blur",
                image.display(),
                roi.width,
                roi.height
            );
        }
        if roi.width < GRID || roi.height < GRID {
            bail!(
                "{}: a {}x{} image is smaller than the {GRID}x{GRID} grid",
                image.display(),
                roi.width,
                roi.height
            );
        }
        let view = frame
            .frame()
            .map_err(|e| anyhow!("{}: {e}", image.display()))?;
        let hsv = stages::to_hsv(&stages::gaussian_blur(
            &stages::to_rgb(&view, config),
            config.blur,
        ));
        let mask_rgb = mask.to_rgb();
        let mut truth = Vec::with_capacity(roi.width * roi.height);
        for y in roi.y..roi.y + roi.height {
            for x in roi.x..roi.x + roi.width {
                let p = &mask_rgb[3 * (y * mask.width + x)..][..3];
                truth.push(p.iter().map(|&c| u32::from(c)).sum::<u32>() > 3 * 127);
            }
        }
        Ok(Labelled {
            path: image.to_path_buf(),
            width: roi.width,
            height: roi.height,
            hsv: hsv
                .data
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect(),
            truth,
            frame,
        })
    }

    /// The true mask's grid: area resize of the 0 / 255 mask, then `> threshold`.
    fn true_grid(&self, threshold: u8) -> Grid {
        let mask = stages::Image {
            width: self.width,
            height: self.height,
            channels: 1,
            data: self
                .truth
                .iter()
                .map(|&t| if t { 255 } else { 0 })
                .collect(),
        };
        let small = stages::resize_area(&mask, GRID, GRID);
        let mut grid = Grid::new(GRID, GRID);
        for (i, &v) in small.data.iter().enumerate() {
            grid.set_bit(i, v > threshold);
        }
        grid
    }
}

pub(super) fn mask_for(masks: &Path, image: &Path) -> Result<PathBuf> {
    let stem = image.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    for candidate in [format!("{stem}_mask.png"), format!("{stem}.png")] {
        let p = masks.join(&candidate);
        if p.is_file() && p != image {
            return Ok(p);
        }
    }
    bail!(
        "{}: no mask {stem}_mask.png or {stem}.png in {}",
        image.display(),
        masks.display()
    )
}

/// The survey images of `dir` (frame files whose stem does not end in `_mask`), sorted.
pub(super) fn survey_images(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        bail!("{}: not a directory of survey images", dir.display());
    }
    let images: Vec<PathBuf> = files::list(dir)?
        .into_iter()
        .filter(|p| {
            !p.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("")
                .ends_with("_mask")
        })
        .collect();
    if images.is_empty() {
        bail!(
            "{}: no survey images (.png, .jpg, .yuyv, .rgb, .bgr besides *_mask files)",
            dir.display()
        );
    }
    Ok(images)
}

/// Pixel and grid counts of one set of images scored with one tree.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Scores {
    /// Images scored.
    pub images: usize,
    /// Line pixels called line.
    pub true_pos: usize,
    /// Other pixels called line.
    pub false_pos: usize,
    /// Line pixels missed.
    pub false_neg: usize,
    /// Other pixels called other.
    pub true_neg: usize,
    /// Grid cells compared (1024 per image).
    pub cells: usize,
    /// Cells where the robot's grid equals the true mask's grid.
    pub cells_equal: usize,
    /// Line cells of the true mask's grid (a grid of nothing but 0 agrees on the others).
    pub cells_line: usize,
}

impl Scores {
    /// Pixels scored.
    pub fn pixels(&self) -> usize {
        self.true_pos + self.false_pos + self.false_neg + self.true_neg
    }

    /// Share of pixels classified as the masks say.
    pub fn accuracy(&self) -> f64 {
        ratio(self.true_pos + self.true_neg, self.pixels()).unwrap_or(1.0)
    }

    /// Share of pixels called line that are line; `None` when none was called line.
    pub fn precision(&self) -> Option<f64> {
        ratio(self.true_pos, self.true_pos + self.false_pos)
    }

    /// Share of line pixels called line; `None` when the masks have no line pixels.
    pub fn recall(&self) -> Option<f64> {
        ratio(self.true_pos, self.true_pos + self.false_neg)
    }

    /// Intersection over union of the line pixels; 1 when there is no line and none was found.
    pub fn iou(&self) -> f64 {
        ratio(
            self.true_pos,
            self.true_pos + self.false_pos + self.false_neg,
        )
        .unwrap_or(1.0)
    }

    /// Share of 32x32 cells where the robot's grid equals the true mask's grid.
    pub fn grid_agreement(&self) -> f64 {
        ratio(self.cells_equal, self.cells).unwrap_or(1.0)
    }

    pub(super) fn json(&self, images: &[PathBuf]) -> Value {
        json!({
            "images": images.iter().map(|p| file_name(p)).collect::<Vec<_>>(),
            "pixels": self.pixels(),
            "accuracy": round4(self.accuracy()),
            "precision": self.precision().map(round4),
            "recall": self.recall().map(round4),
            "iou": round4(self.iou()),
            "grid_agreement": round4(self.grid_agreement()),
        })
    }
}

pub(super) fn ratio(a: usize, b: usize) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

pub(super) fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

pub(super) fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Pixel counts only (no grids): what `--max-depth auto` compares.
pub(super) fn pixel_scores(tree: &Tree, set: &[Labelled]) -> Scores {
    let mut s = Scores {
        images: set.len(),
        ..Scores::default()
    };
    for img in set {
        for (&p, &t) in img.hsv.iter().zip(&img.truth) {
            match (tree.classify(p), t) {
                (true, true) => s.true_pos += 1,
                (true, false) => s.false_pos += 1,
                (false, true) => s.false_neg += 1,
                (false, false) => s.true_neg += 1,
            }
        }
    }
    s
}

/// Pixel counts and the grid agreement through the core's streaming pipeline.
pub(super) fn scores(tree: &Tree, set: &[Labelled], config: &Config) -> Result<Scores> {
    let mut s = pixel_scores(tree, set);
    let mut pre: Box<Preprocessor<{ crate::pipeline::MAX_WIDTH }, 1>> = Box::default();
    for img in set {
        let view = img
            .frame
            .frame()
            .map_err(|e| anyhow!("{}: {e}", img.path.display()))?;
        let processed = pre
            .process(&view, std::slice::from_ref(tree), config)
            .map_err(|e| anyhow!("{}: {e}", img.path.display()))?;
        let robot = *processed.grid(0).context("one tree gives one grid")?;
        let truth = img.true_grid(config.threshold);
        s.cells += robot.len();
        s.cells_equal += robot
            .iter()
            .zip(truth.iter())
            .filter(|(a, b)| a == b)
            .count();
        s.cells_line += truth.count_ones() as usize;
    }
    Ok(s)
}
