//! An animated GIF of a simulated run (`sim --animation`, `demo`): the camera view with the
//! colour tree's mask, the 32x32 grid and the top view with the path so far, side by side.

use std::path::Path;

use anyhow::{Context, Result};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Rgb, RgbImage};
use trajguide_core::{Config, Frame, PixelFormat, Preprocessor, Tree};
use trajguide_hal_mock::sim::World;

use crate::pictures;

/// Height of each panel (px).
const PANEL: u32 = 150;
/// One animation frame per this many camera frames.
const EVERY: u32 = 3;
/// At most this many animation frames in the GIF (the frames kept are thinned evenly).
const MAX_FRAMES: usize = 120;

/// The frames collected during a run.
pub struct Animation {
    config: Config,
    tree: Tree,
    pre: Box<Preprocessor<640, 1, 5>>,
    /// Camera and grid panel, and the number of path points driven by then.
    frames: Vec<(RgbImage, usize)>,
    /// One frame kept per this many camera frames: [`EVERY`], doubled each time twice
    /// [`MAX_FRAMES`] are kept, so a run of any length keeps at most that many in memory.
    stride: u32,
    /// Camera frames per second.
    fps: f32,
}

impl Animation {
    /// An animation of a run at `fps` camera frames per second through `config` and `tree`.
    pub fn new(config: Config, tree: Tree, fps: f32) -> Animation {
        Animation {
            config,
            tree,
            pre: Box::default(),
            frames: Vec::new(),
            stride: EVERY,
            fps: fps.max(0.1),
        }
    }

    /// Whether camera frame number `n` goes into the animation.
    pub fn wants(&self, n: u32) -> bool {
        n.is_multiple_of(self.stride)
    }

    /// Camera frame number `n` (RGB, `w` x `h`), rendered when `driven` path points were done.
    pub fn frame(&mut self, n: u32, rgb: &[u8], (w, h): (usize, usize), driven: usize) {
        if !self.wants(n) {
            return;
        }
        let Some(cam) = RgbImage::from_raw(w as u32, h as u32, rgb.to_vec()) else {
            return;
        };
        let mut cam = image::imageops::thumbnail(&cam, PANEL * w as u32 / h as u32, PANEL);
        let grid = Frame::new(rgb, w, h, PixelFormat::Rgb888)
            .ok()
            .and_then(|f| {
                let out = self
                    .pre
                    .process(&f, std::slice::from_ref(&self.tree), &self.config)
                    .ok()?;
                out.grid(0).map(|g| pictures::grid_image(g, 5))
            })
            .unwrap_or_else(|| RgbImage::from_pixel(160, 160, Rgb([30, 30, 30])));
        tint(&mut cam, &self.tree);
        self.frames
            .push((pictures::side_by_side(&[cam, grid], PANEL), driven));
        if self.frames.len() >= 2 * MAX_FRAMES {
            // Frames 0, s, 2s, ... kept: the even ones are those of stride 2s.
            let mut i = 0;
            self.frames.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.stride = self.stride.saturating_mul(2);
        }
    }

    /// Writes the GIF: each frame's panels with the top view (`top` draws the path up to a
    /// number of points) beside them, looping, at 5x the simulated speed.
    pub fn write(
        &self,
        path: &Path,
        world: &World,
        top: impl Fn(&World, usize) -> RgbImage,
    ) -> Result<()> {
        let step = self.frames.len().div_ceil(MAX_FRAMES).max(1);
        let frame_ms = 1000.0 * self.stride as f32 * step as f32 / self.fps;
        let delay = Delay::from_numer_denom_ms((frame_ms / 5.0) as u32, 1);
        let mut bytes = Vec::new();
        {
            let mut gif = GifEncoder::new_with_speed(&mut bytes, 20);
            gif.set_repeat(Repeat::Infinite)?;
            for (panels, driven) in self.frames.iter().step_by(step) {
                let view = top(world, *driven);
                let view = image::imageops::thumbnail(
                    &view,
                    (view.width() as u64 * panels.height() as u64 / view.height().max(1) as u64)
                        as u32,
                    panels.height(),
                );
                let both = pictures::side_by_side(&[panels.clone(), view], panels.height());
                let rgba = image::DynamicImage::ImageRgb8(both).to_rgba8();
                gif.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))?;
            }
        }
        crate::atomic::write(path, &bytes).with_context(|| format!("{}", path.display()))
    }
}

/// The tree's mask tinted magenta on a (small) camera picture.
fn tint(img: &mut RgbImage, tree: &Tree) {
    let data = crate::stages::Image {
        width: img.width() as usize,
        height: img.height() as usize,
        channels: 3,
        data: img.as_raw().clone(),
    };
    let mask = crate::stages::tree_mask(&crate::stages::to_hsv(&data), tree);
    for (px, &m) in img.pixels_mut().zip(&mask.data) {
        if m > 0 {
            for (c, t) in px.0.iter_mut().zip([255u16, 0, 255]) {
                *c = ((*c as u16 * 2 + t * 3) / 5) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_run_keeps_a_bounded_number_of_evenly_spaced_frames() {
        let tree = crate::assets::default_tree("yellow").unwrap().trees()[0].clone();
        let mut a = Animation::new(Config::new(), tree, 30.0);
        let (w, h) = (64, 48);
        let rgb = vec![90u8; w * h * 3];
        let mut kept_at = Vec::new();
        for n in 0..3000u32 {
            if a.wants(n) {
                kept_at.push(n);
            }
            a.frame(n, &rgb, (w, h), n as usize);
            assert!(
                a.frames.len() < 2 * MAX_FRAMES,
                "frame {n}: {} kept",
                a.frames.len()
            );
        }
        // 3000 camera frames at one in 3 would be 1000 animation frames; the stride doubled
        // twice (3 → 6 → 12 → 24) and the frames kept are every 24th from the start.
        assert_eq!(a.stride, 24);
        let driven: Vec<usize> = a.frames.iter().map(|(_, d)| *d).collect();
        assert_eq!(driven.len(), 3000usize.div_ceil(24));
        assert!(driven.iter().enumerate().all(|(i, &d)| d == 24 * i));
        assert_eq!(kept_at.first(), Some(&0));
    }
}
