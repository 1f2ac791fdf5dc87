//! Pictures of what the robot sees: frames, stage images, masks and grids as PNG.

use std::path::Path;

use anyhow::{Context, Result};
use image::{ImageBuffer, Rgb, RgbImage, imageops};
use trajguide_core::Grid;

use crate::stages::Image;

/// An RGB image of a stage: RGB as is, one channel as grey, and HSV as three grey panels
/// (H scaled from 0..=179 to 0..=255, then S, then V) side by side.
pub fn stage_image(img: &Image, hsv: bool) -> RgbImage {
    let (w, h) = (img.width as u32, img.height as u32);
    match (img.channels, hsv) {
        (3, false) => RgbImage::from_raw(w, h, img.data.clone()).expect("sizes agree"),
        (3, true) => {
            let mut out = RgbImage::new(w * 3, h);
            for (i, p) in img.data.chunks_exact(3).enumerate() {
                let (x, y) = ((i % img.width) as u32, (i / img.width) as u32);
                let hue = (p[0] as u32 * 255 / 179) as u8;
                for (k, v) in [hue, p[1], p[2]].into_iter().enumerate() {
                    out.put_pixel(x + k as u32 * w, y, Rgb([v, v, v]));
                }
            }
            out
        }
        _ => ImageBuffer::from_fn(w, h, |x, y| {
            let v = img.data[(y * w + x) as usize];
            Rgb([v, v, v])
        }),
    }
}

/// The grid with `cell` pixels per cell: line cells white, others dark grey, thin gaps between.
pub fn grid_image(grid: &Grid, cell: u32) -> RgbImage {
    let (gw, gh) = (grid.width() as u32, grid.height() as u32);
    ImageBuffer::from_fn(gw * cell, gh * cell, |x, y| {
        let on = grid.get((x / cell) as usize, (y / cell) as usize);
        let gap = cell >= 4 && (x % cell == 0 || y % cell == 0);
        match (on, gap) {
            (_, true) => Rgb([90, 90, 90]),
            (true, false) => Rgb([255, 255, 255]),
            (false, false) => Rgb([30, 30, 30]),
        }
    })
}

/// Images scaled to a common height and placed left to right with a white margin.
pub fn side_by_side(images: &[RgbImage], height: u32) -> RgbImage {
    let margin = 8;
    let scaled: Vec<RgbImage> = images
        .iter()
        .map(|im| {
            let w = (im.width() as u64 * height as u64 / im.height().max(1) as u64).max(1) as u32;
            imageops::resize(im, w, height, imageops::FilterType::Nearest)
        })
        .collect();
    let total: u32 = scaled.iter().map(|i| i.width() + margin).sum::<u32>() + margin;
    let mut out = RgbImage::from_pixel(total, height + 2 * margin, Rgb([255, 255, 255]));
    let mut x = margin;
    for im in &scaled {
        imageops::replace(&mut out, im, x as i64, margin as i64);
        x += im.width() + margin;
    }
    out
}

/// Encodes `img` as PNG and writes it atomically.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .context("PNG encoding failed")?;
    crate::atomic::write(path, &bytes)
}
