//! `trajguide capture`: camera frames to PNG files — the survey images `threshold train`
//! learns a colour tree from (paint a mask beside each, white = line), or frames to replay
//! later with `drive --camera DIR`.
//!
//! Frames are converted to RGB exactly as the preprocessing does (OpenCV's
//! `COLOR_YUV2RGB_YUYV`), so a PNG replays to the same grid as the live frame. One frame is
//! kept every `--every` seconds; each file is written to a temporary name and renamed.
//! Numbering continues after the highest `frame_NNNN.png` already in the directory, so a
//! second capture adds to a survey and never overwrites it.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use trajguide_core::Config;
use trajguide_core::hal::Camera as _;
use trajguide_hal_linux::camera::{self, CameraConfig};

use crate::{progress, web};

/// Options of `trajguide capture`.
#[derive(clap::Args, Clone, Debug)]
pub struct CaptureOptions {
    /// `auto` (the D415), /dev/videoN, or a directory of frames.
    #[arg(long, default_value = "auto")]
    pub camera: String,
    /// Directory for frame_NNNN.png (created if missing; numbering continues after existing
    /// frames).
    #[arg(long)]
    pub output: PathBuf,
    /// Frames to keep.
    #[arg(long, allow_hyphen_values = true, default_value_t = 40, value_parser = crate::bounds::count::<usize>(1, 1_000_000))]
    pub count: usize,
    /// Seconds between two kept frames (move the robot or the light between them).
    #[arg(long, allow_hyphen_values = true, default_value_t = 1.0, value_parser = crate::bounds::real(0.0, 3600.0))]
    pub every: f32,
    /// Camera frame rate (6, 15 or 30 for the D415).
    #[arg(long, allow_hyphen_values = true, default_value_t = 15.0, value_parser = crate::bounds::positive(1000.0))]
    pub fps: f32,
    /// The live view (docs/live-view.md): every frame, the shipped yellow tree's mask, and
    /// a stop button that ends the capture.
    #[command(flatten)]
    pub web: crate::web::WebArgs,
}

/// Runs the command; returns the summary.
pub fn run(o: &CaptureOptions) -> Result<String> {
    // --every and --count are bounded as the command line is parsed (docs/cli.md).
    let mut config = CameraConfig::default();
    config.fps = o.fps;
    crate::paths::output_dir(&o.output)?;
    let mut camera = camera::open(&o.camera, config)?;
    crate::paths::input(Path::new(&o.camera));
    crate::paths::create_output_dir(&o.output)?;
    let first = next_number(&o.output)?;
    if first
        .checked_add(o.count)
        .is_none_or(|end| end > MAX_FRAME_NUMBER)
    {
        bail!(
            "{}: frame numbers would pass frame_{MAX_FRAME_NUMBER}.png; capture into a new directory",
            o.output.display()
        );
    }
    let tree = crate::assets::default_tree("yellow")?;
    let tree = tree.trees().first().context("the tree set is empty")?;
    let web = web::robot::start(&o.web, Config::new(), tree, false)?;
    let bar = progress::bar(o.count as u64, "capturing");
    let mut kept = 0;
    let mut last = None;
    let mut rate = web::robot::Rate::default();
    while kept < o.count {
        if let Some(v) = &web
            && v.teleop()
                .poll()
                .contains(&web::Input::Key(crate::robot::teleop::Key::Stop))
        {
            bar.finish_and_clear();
            return Ok(match kept {
                0 => "stopped from the page before the first frame\n".to_owned(),
                _ => format!(
                    "{kept} frames -> {}/frame_{first:04}.png .. frame_{:04}.png (stopped from the page)\n",
                    o.output.display(),
                    first + kept - 1
                ),
            });
        }
        let now = camera.now();
        match camera.poll_frame(now) {
            Ok(c) => {
                rate.frame(c.timestamp);
                if let Some(v) = web.as_ref().filter(|v| v.wants_frame()) {
                    let picture =
                        web::robot::watched(Some(v)).then(|| web::robot::picture(&c.frame));
                    let status = web::Status {
                        mode: "capture",
                        t_s: c.timestamp.seconds_since(trajguide_core::hal::Instant(0)),
                        wall_ms: web::snapshot::wall_ms(),
                        state: format!("captured {kept} of {}", o.count),
                        fps: rate.fps(),
                        ..web::Status::default()
                    };
                    v.publish(web::Snapshot { picture, status });
                }
                if last.is_some_and(|t| c.timestamp.seconds_since(t) < o.every) {
                    continue;
                }
                last = Some(c.timestamp);
                let rgb = crate::stages::to_rgb(&c.frame, &Config::new());
                let path = o.output.join(format!("frame_{:04}.png", first + kept));
                if path.exists() {
                    bail!("{}: exists; nothing was overwritten", path.display());
                }
                crate::pictures::save_png(&crate::pictures::stage_image(&rgb, false), &path)?;
                kept += 1;
                bar.inc(1);
            }
            Err(nb::Error::WouldBlock) => camera.wait(Duration::from_millis(50)),
            Err(nb::Error::Other(e)) => {
                bar.finish_and_clear();
                bail!("after {kept} of {} frames: {e}", o.count);
            }
        }
    }
    bar.finish_and_clear();
    Ok(format!(
        "{kept} frames -> {}/frame_{first:04}.png .. frame_{:04}.png\n",
        o.output.display(),
        first + kept - 1
    ))
}

/// The highest frame number `capture` writes: numbering never wraps onto existing files.
pub const MAX_FRAME_NUMBER: usize = 99_999_999;

/// One more than the highest `frame_NNNN.png` in `dir` (0 when there is none).
fn next_number(dir: &std::path::Path) -> Result<usize> {
    let mut next = 0;
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let name = entry?.file_name();
        let n = name
            .to_str()
            .and_then(|n| n.strip_prefix("frame_"))
            .and_then(|n| n.strip_suffix(".png"))
            .and_then(|n| n.parse::<usize>().ok());
        if let Some(n) = n {
            next = next.max(n.saturating_add(1));
        }
    }
    Ok(next)
}
