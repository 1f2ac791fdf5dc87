//! `trajguide stream`: the robot's guide for another program. Frames come in on stdin; for
//! each, one JSON line goes out on stdout with what the guide made of it (`docs/stream.md`).
//!
//! Every frame goes through the same `Guide::step` as on the robot — preprocessing, line rule,
//! network or baseline, control law and safety — with the frame's time at `n / fps` seconds,
//! so a run is reproducible. Nothing drives motors: the wheel command is reported instead.

use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use trajguide_core::PixelFormat;
use trajguide_core::guide::Guide;
use trajguide_core::hal::{Camera, Captured, ErrorKind, Instant};
use trajguide_core::preprocess::Grid;
use trajguide_core::tree::Follow;
use trajguide_hal_linux::files::{self, OwnedFrame};

use crate::controller::{self, Controller};
use crate::network::Steering;
use crate::pipeline::{MAX_WIDTH, PreprocessArgs};
use crate::robot::{LastCommand, NoEStop};
use crate::{assets, bounds, output};

/// Largest encoded (PNG or JPEG) frame accepted, bytes.
pub const MAX_ENCODED: usize = 64 << 20;
/// Longest header line, bytes.
const MAX_HEADER: u64 = 64;

/// Options of `trajguide stream`.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// mlp, mlp-f32, cnn, cnn-f32 (shipped), baseline, or a .tgm file.
    #[arg(long, default_value = "mlp")]
    pub model: String,
    /// Colour tree JSON; default: the shipped yellow-tape tree.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// robot.json (speeds, geometry, safety, line rule), as on the robot.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The frames' rate: frame n is taken at n / fps seconds.
    #[arg(long, allow_hyphen_values = true, default_value_t = 30.0, value_parser = bounds::positive(1000.0))]
    pub fps: f32,
    /// The robot's preprocessing (must match the model's).
    #[command(flatten)]
    pub preprocess: PreprocessArgs,
}

/// Runs the command: every frame on stdin to one JSON line on stdout; the count on stderr.
pub fn run(a: &Args) -> Result<String> {
    let controller = Controller::parse(&a.model)?;
    if let Controller::Expert = controller {
        bail!("the expert needs the simulator; use a model or baseline");
    }
    let trees = match &a.tree {
        Some(p) => assets::read_tree(p)?,
        None => assets::default_tree("yellow")?,
    };
    if trees.trees().is_empty() {
        bail!("the tree set is empty");
    }
    let config = a.preprocess.config()?;
    if let Some(note) = controller.check(&config, &trees)? {
        output::stderr(&format!("{note}\n"));
    }
    let (robot, _) = crate::robot::settings::read(a.config.as_deref())?;
    let robot = robot.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let drive = |steering: Steering<'_, '_>| -> Result<u64> {
        let mut guide: Box<Guide<Steering<'_, '_>, MAX_WIDTH, 1, 7>> = Box::new(Guide::new(
            config,
            trees.clone(),
            Follow::Index(0),
            steering,
            robot,
        ));
        let stdin = std::io::stdin();
        let mut input = stdin.lock();
        let mut camera = OneFrame::default();
        let mut wheels = LastCommand::default();
        let mut n = 0u64;
        while let Some(frame) = read_frame(&mut input, n)? {
            let now = Instant((n as f64 * 1e6 / f64::from(a.fps)) as u64);
            camera.next = Some(frame);
            let r = guide.step(now, &mut camera, &mut wheels, &mut NoEStop);
            let raw = guide.steering().take_raw();
            let grid = guide.steering().take_grid();
            let line = serde_json::json!({
                "frame": n,
                "t": now.seconds_since(Instant(0)),
                "cells": grid.map(|g| g.count_ones()),
                "grid": grid.map(|g| bits(&g)),
                "sight": r.sight.map(|s| s.to_string()),
                "raw": raw,
                "direction": r.direction.map(|(l, a)| [l, a]),
                "state": format!("{:?}", r.state),
                "transition": r.transition.map(|t| t.reason.to_string()),
                "wheels_rpm": [r.command.left_rpm, r.command.right_rpm],
                "frame_error": r.frame_error.map(|e| e.to_string()),
            });
            output::stdout(&format!("{line}\n"))?;
            n += 1;
        }
        Ok(n)
    };
    let frames = match controller {
        Controller::Model(bytes) => {
            controller::with_network(&bytes, &config, |net| drive(Steering::network(net)))??
        }
        _ => drive(Steering::baseline())?,
    };
    output::stderr(&format!("stream: {frames} frames\n"));
    Ok(String::new())
}

/// A grid as text, row-major from the top-left cell, `1` = line.
fn bits(g: &Grid) -> String {
    (0..g.len())
        .map(|i| if g.bit(i) { '1' } else { '0' })
        .collect()
}

/// The camera: the frame just read, once.
#[derive(Default)]
struct OneFrame {
    next: Option<OwnedFrame>,
    current: Option<OwnedFrame>,
}

impl Camera for OneFrame {
    type Error = ErrorKind;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, ErrorKind> {
        let Some(frame) = self.next.take() else {
            return Err(nb::Error::WouldBlock);
        };
        let frame = self.current.insert(frame);
        Ok(Captured {
            frame: frame
                .frame()
                .map_err(|_| nb::Error::Other(ErrorKind::Other))?,
            timestamp: now,
        })
    }
}

/// Reads frame `n`: a header line (`yuyv W H`, `rgb W H`, `bgr W H`, or `png N` / `jpeg N`),
/// then its bytes. `None` at the end of the input, between frames.
fn read_frame(input: &mut impl BufRead, n: u64) -> Result<Option<OwnedFrame>> {
    let mut header = Vec::new();
    input
        .by_ref()
        .take(MAX_HEADER)
        .read_until(b'\n', &mut header)
        .with_context(|| format!("frame {n}: reading stdin"))?;
    if header.is_empty() {
        return Ok(None);
    }
    let text = String::from_utf8_lossy(&header);
    if !text.ends_with('\n') {
        bail!(
            "frame {n}: header `{}` is not one line of `FORMAT WIDTH HEIGHT` or `png|jpeg BYTES`",
            text.trim_end().escape_debug()
        );
    }
    let words: Vec<&str> = text.split_whitespace().collect();
    let number = |s: &str, what: &str, max: usize| -> Result<usize> {
        match s.parse::<usize>() {
            Ok(v) if (1..=max).contains(&v) => Ok(v),
            _ => bail!("frame {n}: {what} `{s}` is not 1..={max}"),
        }
    };
    let (format, width, height, len) = match words[..] {
        [f @ ("yuyv" | "rgb" | "bgr"), w, h] => {
            let format = match f {
                "yuyv" => PixelFormat::Yuyv422,
                "rgb" => PixelFormat::Rgb888,
                _ => PixelFormat::Bgr888,
            };
            let (w, h) = (
                number(w, "width", MAX_WIDTH)?,
                number(h, "height", MAX_WIDTH)?,
            );
            (Some(format), w, h, w * h * format.bytes_per_pixel())
        }
        ["png" | "jpeg", len] => (None, 0, 0, number(len, "length", MAX_ENCODED)?),
        _ => bail!(
            "frame {n}: header `{}` is not `yuyv|rgb|bgr WIDTH HEIGHT` or `png|jpeg BYTES`",
            text.trim_end().escape_debug()
        ),
    };
    let mut data = vec![0u8; len];
    let mut got = 0;
    while got < len {
        match input.read(&mut data[got..]) {
            Ok(0) => bail!("frame {n}: {got} of {len} bytes before the end of the input"),
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => bail!("frame {n}: reading stdin: {e}"),
        }
    }
    Ok(Some(match format {
        Some(format) => OwnedFrame {
            data,
            width,
            height,
            format,
        },
        None => files::decode(Path::new(&format!("frame {n}")), &data)
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    }))
}
