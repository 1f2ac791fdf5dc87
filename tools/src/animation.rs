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
/// At most this many animation frames (later ones are thinned evenly).
const MAX_FRAMES: usize = 120;

/// The frames collected during a run.
pub struct Animation {
    config: Config,
    tree: Tree,
    pre: Box<Preprocessor<640, 1, 5>>,
    /// Camera and grid panel, and the number of path points driven by then.
    frames: Vec<(RgbImage, usize)>,
    /// Milliseconds of simulated time between two animation frames.
    frame_ms: u32,
}

impl Animation {
    /// An animation of a run at `fps` camera frames per second through `config` and `tree`.
    pub fn new(config: Config, tree: Tree, fps: f32) -> Animation {
        Animation {
            config,
            tree,
            pre: Box::default(),
            frames: Vec::new(),
            frame_ms: (1000.0 * EVERY as f32 / fps.max(0.1)) as u32,
        }
    }

    /// Whether camera frame number `n` goes into the animation.
    pub fn wants(&self, n: u32) -> bool {
        n.is_multiple_of(EVERY)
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
        let delay = Delay::from_numer_denom_ms(self.frame_ms * step as u32 / 5, 1);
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
