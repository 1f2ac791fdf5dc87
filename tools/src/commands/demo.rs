//! `trajguide demo`: the main job on built-in defaults. The shipped int8 MLP drives the
//! simulator on a track it was not trained on, in low light with objects across the tape;
//! the report, a top view of the lap and an animation of it are written.

use std::path::PathBuf;

use anyhow::Result;

use crate::controller::Controller;
use crate::simulate::{self, SimOptions};
use crate::world::{self, Light};

/// Options of `trajguide demo`.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// oval, figure8, s-curve, random:SEED (training used random:1000..1059) or hard:SEED.
    #[arg(long, default_value = "random:9001", value_parser = crate::bounds::checked(world::track))]
    pub track: String,
    /// Controller: mlp, mlp-f32, cnn, cnn-f32 (shipped), baseline, expert or a .tgm file.
    #[arg(long, default_value = "mlp")]
    pub controller: String,
    /// Output directory (report.json, run.png and run.gif).
    #[arg(long, default_value = "trajguide-demo")]
    pub output: PathBuf,
}

/// Runs the demo; prints the report and writes the run picture and report to `--output`.
pub fn run(a: &Args) -> Result<String> {
    // Everything is checked before the directory is made.
    crate::paths::output_dir(&a.output)?;
    // A model made for other preprocessing is refused here, not after the directory is made.
    Controller::parse(&a.controller)?.check(
        &trajguide_core::Config::new(),
        &crate::assets::default_tree("yellow")?,
    )?;
    crate::paths::create_output_dir(&a.output)?;
    let c = world::condition("low+occlusion")?;
    let (report, plot) = (a.output.join("report.json"), a.output.join("run.png"));
    let animation = a.output.join("run.gif");
    let text = simulate::run(&SimOptions {
        track: a.track.clone(),
        controller: a.controller.clone(),
        light: Light::Low,
        clutter: c.clutter,
        occlusion: c.occlusion,
        report: Some(report.clone()),
        plot: Some(plot.clone()),
        animation: Some(animation.clone()),
        ..SimOptions::default()
    })?;
    Ok(format!(
        "demo: low light, {} objects across the tape, {}\n{text}wrote {}, {} and {}\n",
        c.occlusion,
        a.track,
        plot.display(),
        animation.display(),
        report.display()
    ))
}
