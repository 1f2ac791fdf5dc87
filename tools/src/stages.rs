//! Stage-by-stage preprocessing on whole images, written as plainly as possible.
//!
//! This is the *reference*: every stage materialises a full image, exactly as the OpenCV calls of
//! `docs/preprocessing.md` would. The blur is the direct 2-D weighted sum (not separable passes), and
//! the area downsample follows OpenCV's `computeResizeAreaTab` / `ResizeArea_Invoker` literally,
//! table entries and all. Tests compare the fused pass of `trajguide-core` with it, and it with
//! OpenCV's own outputs; the CLI uses it for `--stages` pictures. It is not meant to be fast.

use trajguide_core::preprocess::{Blur, Config, Grid, color};
use trajguide_core::tree::Tree;
use trajguide_core::{Frame, PixelFormat};

/// An 8-bit image with `channels` interleaved channels.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 1 or 3.
    pub channels: usize,
    /// Row-major bytes.
    pub data: Vec<u8>,
}

impl Image {
    fn at(&self, x: usize, y: usize, c: usize) -> u8 {
        self.data[(y * self.width + x) * self.channels + c]
    }
}

/// Every intermediate of one frame.
#[derive(Clone, Debug)]
pub struct Stages {
    /// The region of interest as RGB.
    pub rgb: Image,
    /// After the Gaussian blur.
    pub blurred: Image,
    /// HSV, OpenCV scale.
    pub hsv: Image,
    /// Colour-tree mask, 0 / 255.
    pub mask: Image,
    /// The area-downsampled mask, 8-bit.
    pub small: Image,
    /// `small > threshold`.
    pub grid: Grid,
}

/// The frame (cut to the configured region of interest) as RGB.
pub fn to_rgb(frame: &Frame<'_>, config: &Config) -> Image {
    let (x0, y0, w, h) = match config.roi {
        Some(r) => (r.x, r.y, r.width, r.height),
        None => (0, 0, frame.width(), frame.height()),
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for y in y0..y0 + h {
        let row = frame.row(y).expect("region inside the frame");
        for x in x0..x0 + w {
            let px = match frame.format() {
                PixelFormat::Rgb888 => [row[3 * x], row[3 * x + 1], row[3 * x + 2]],
                PixelFormat::Bgr888 => [row[3 * x + 2], row[3 * x + 1], row[3 * x]],
                PixelFormat::Yuyv422 => {
                    let m = &row[(x / 2) * 4..(x / 2) * 4 + 4];
                    let luma = if x % 2 == 0 { m[0] } else { m[2] };
                    color::yuv_to_rgb(luma, m[1], m[3])
                }
            };
            data.extend_from_slice(&px);
        }
    }
    Image {
        width: w,
        height: h,
        channels: 3,
        data,
    }
}

fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let mut i = i;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * (n - 1) - i };
    }
    i as usize
}

/// `cv2.GaussianBlur(img, (k, k), 0)` as the direct sum `(Σ k_i k_j p_ij + half) >> bits`.
pub fn gaussian_blur(img: &Image, blur: Blur) -> Image {
    let w = blur.weights();
    let r = blur.radius() as isize;
    let shift = blur.shift();
    let mut out = img.clone();
    if blur == Blur::None {
        return out;
    }
    for y in 0..img.height {
        for x in 0..img.width {
            for c in 0..img.channels {
                let mut acc = 0u64;
                for (i, &wy) in w.iter().enumerate() {
                    for (j, &wx) in w.iter().enumerate() {
                        let sy = reflect(y as isize + i as isize - r, img.height);
                        let sx = reflect(x as isize + j as isize - r, img.width);
                        acc += wy as u64 * wx as u64 * img.at(sx, sy, c) as u64;
                    }
                }
                out.data[(y * img.width + x) * img.channels + c] =
                    ((acc + (1 << (shift - 1))) >> shift) as u8;
            }
        }
    }
    out
}

/// `cv2.cvtColor(img, cv2.COLOR_RGB2HSV)`.
pub fn to_hsv(img: &Image) -> Image {
    let data = img
        .data
        .chunks_exact(3)
        .flat_map(|p| color::rgb_to_hsv([p[0], p[1], p[2]]))
        .collect();
    Image {
        data,
        ..img.clone()
    }
}

/// The colour tree applied to every HSV pixel: 255 = line.
pub fn tree_mask(hsv: &Image, tree: &Tree) -> Image {
    let data = hsv
        .data
        .chunks_exact(3)
        .map(|p| {
            if tree.classify([p[0], p[1], p[2]]) {
                255
            } else {
                0
            }
        })
        .collect();
    Image {
        width: hsv.width,
        height: hsv.height,
        channels: 1,
        data,
    }
}

struct Alpha {
    di: usize,
    si: usize,
    alpha: f32,
}

/// OpenCV's `computeResizeAreaTab`.
fn area_tab(ssize: usize, dsize: usize, scale: f64) -> Vec<Alpha> {
    let mut tab = Vec::new();
    for dx in 0..dsize {
        let fsx1 = dx as f64 * scale;
        let fsx2 = fsx1 + scale;
        let cell_width = scale.min(ssize as f64 - fsx1);
        let mut sx1 = fsx1.ceil() as usize;
        let mut sx2 = fsx2.floor() as usize;
        sx2 = sx2.min(ssize - 1);
        sx1 = sx1.min(sx2);
        if sx1 as f64 - fsx1 > 1e-3 {
            tab.push(Alpha {
                di: dx,
                si: sx1 - 1,
                alpha: ((sx1 as f64 - fsx1) / cell_width) as f32,
            });
        }
        for sx in sx1..sx2 {
            tab.push(Alpha {
                di: dx,
                si: sx,
                alpha: (1.0 / cell_width) as f32,
            });
        }
        if fsx2 - sx2 as f64 > 1e-3 {
            tab.push(Alpha {
                di: dx,
                si: sx2,
                alpha: ((fsx2 - sx2 as f64).min(1.0).min(cell_width) / cell_width) as f32,
            });
        }
    }
    tab
}

/// `cv2.resize(mask, (gw, gh), interpolation=cv2.INTER_AREA)` for a one-channel image at least
/// as large as the output.
pub fn resize_area(img: &Image, gw: usize, gh: usize) -> Image {
    let (sw, sh) = (img.width, img.height);
    let scale_x = 1.0 / (gw as f64 / sw as f64);
    let scale_y = 1.0 / (gh as f64 / sh as f64);
    let fast = (scale_x - scale_x.round()).abs() < f64::EPSILON
        && (scale_y - scale_y.round()).abs() < f64::EPSILON;
    let mut out = vec![0u8; gw * gh];
    if fast {
        let (bw, bh) = (scale_x.round() as usize, scale_y.round() as usize);
        let scale = 1.0f32 / (bw * bh) as f32;
        for dy in 0..gh {
            for dx in 0..gw {
                let mut sum = 0i32;
                for y in dy * bh..(dy + 1) * bh {
                    for x in dx * bw..(dx + 1) * bw {
                        sum += img.at(x, y, 0) as i32;
                    }
                }
                out[dy * gw + dx] = saturate_round(sum as f32 * scale);
            }
        }
    } else {
        let xtab = area_tab(sw, gw, scale_x);
        let ytab = area_tab(sh, gh, scale_y);
        let mut sum = vec![0.0f32; gw];
        let mut buf = vec![0.0f32; gw];
        let mut prev_dy = ytab[0].di;
        for entry in &ytab {
            buf.fill(0.0);
            for a in &xtab {
                buf[a.di] += img.at(a.si, entry.si, 0) as f32 * a.alpha;
            }
            if entry.di != prev_dy {
                for dx in 0..gw {
                    out[prev_dy * gw + dx] = saturate_round(sum[dx]);
                    sum[dx] = entry.alpha * buf[dx];
                }
                prev_dy = entry.di;
            } else {
                for dx in 0..gw {
                    sum[dx] += entry.alpha * buf[dx];
                }
            }
        }
        for dx in 0..gw {
            out[prev_dy * gw + dx] = saturate_round(sum[dx]);
        }
    }
    Image {
        width: gw,
        height: gh,
        channels: 1,
        data: out,
    }
}

/// `saturate_cast<uchar>(float)`: round half to even, clamp to 0..=255.
fn saturate_round(x: f32) -> u8 {
    x.round_ties_even().clamp(0.0, 255.0) as u8
}

/// Runs every stage on `frame`. Panics if the frame and settings are not ones the fused pass
/// accepts (callers check with the fused pass first).
pub fn run(frame: &Frame<'_>, tree: &Tree, config: &Config) -> Stages {
    let rgb = to_rgb(frame, config);
    let blurred = gaussian_blur(&rgb, config.blur);
    let hsv = to_hsv(&blurred);
    let mask = tree_mask(&hsv, tree);
    let small = resize_area(&mask, config.grid_width, config.grid_height);
    let mut grid = Grid::new(config.grid_width, config.grid_height);
    for (i, &v) in small.data.iter().enumerate() {
        grid.set_bit(i, v > config.threshold);
    }
    Stages {
        rgb,
        blurred,
        hsv,
        mask,
        small,
        grid,
    }
}
