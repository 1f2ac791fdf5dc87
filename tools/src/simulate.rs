//! One closed-loop run in the simulated world, headless: the work of `trajguide sim` and
//! `trajguide demo`, with its report (JSON) and top-view picture.

use std::cell::RefCell;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use image::{Rgb, RgbImage};
use trajguide_hal_mock::sim::{Report, SimConfig, World};

use crate::animation::Animation;
use crate::bounds;
use crate::controller::{Controller, Watch};
use crate::pipeline::{self, PreprocessArgs};
use crate::trace::Trace;
use crate::web::sim::Latency;
use crate::web::{View, Viewer};
use crate::world::{Light, Tape, WorldArgs, track, track_json};

/// Options of `trajguide sim`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct SimOptions {
    /// oval, figure8, s-curve, random:SEED (gentle) or hard:SEED (0.3 m turns, a hairpin,
    /// chicanes).
    #[arg(long, default_value = "oval", value_parser = bounds::checked(track))]
    pub track: String,
    /// baseline, expert, a shipped model (mlp, mlp-f32, cnn, cnn-f32), a model file (.tgm),
    /// or teleop (steered from the page; needs --web).
    #[arg(long, default_value = "baseline")]
    pub controller: String,
    /// Colour tree: its tree named like the colour, or its only tree; default: the shipped
    /// yellow tree or the built-in hand-made tree of the colour.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// Light.
    #[arg(long, value_enum, default_value_t = Light::Full)]
    pub light: Light,
    /// Camera frames per second.
    #[arg(long, allow_hyphen_values = true, default_value_t = 6.0, value_parser = bounds::positive(60.0))]
    pub fps: f32,
    /// Top speed v_max (m/s).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.5, value_parser = bounds::positive(5.0))]
    pub speed: f32,
    /// Laps to drive.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1, value_parser = bounds::count::<u32>(1, 1000))]
    pub laps: u32,
    /// Time limit (simulated seconds).
    #[arg(long, allow_hyphen_values = true, default_value_t = 120.0, value_parser = bounds::positive(bounds::MAX_SIM_SECONDS))]
    pub seconds: f32,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Tape colour.
    #[arg(long, value_enum, default_value_t = Tape::Yellow)]
    pub color: Tape,
    /// Objects on the floor beside the track (a third of them of the tape's hue).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0, value_parser = bounds::count::<usize>(0, 1000))]
    pub clutter: usize,
    /// Objects lying across the tape.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0, value_parser = bounds::count::<usize>(0, 100))]
    pub occlusion: usize,
    /// Damaged tape, vignetting, camera mount and latency.
    #[command(flatten)]
    pub world: WorldArgs,
    /// Write the run's report (JSON) to this file.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write a top view of the run (PNG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Save every sixth camera frame of the first minute, with its grid, into this directory.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Write an animation of the run (GIF): the camera view with the line mask, the grid and
    /// the top view, side by side, at 5x speed.
    #[arg(long)]
    pub animation: Option<PathBuf>,
    /// Write every control step as a row of CSV: time, pose, distance from the line, safety
    /// state, what the line rule saw, direction and wheel commands (docs/hard-worlds.md).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// The robot's preprocessing (must match the model's).
    #[command(flatten)]
    pub preprocess: PreprocessArgs,
    /// robot.json, the same file the robot uses (speeds, geometry, safety, line rule,
    /// search); --speed overrides its v_max.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The live view (docs/live-view.md); the run is then paced to real time.
    #[command(flatten)]
    pub web: crate::web::WebArgs,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            track: "oval".into(),
            controller: "baseline".into(),
            tree: None,
            light: Light::Full,
            fps: 6.0,
            speed: 0.5,
            laps: 1,
            seconds: 120.0,
            seed: 1,
            color: Tape::Yellow,
            clutter: 0,
            occlusion: 0,
            world: WorldArgs::default(),
            report: None,
            plot: None,
            frames: None,
            animation: None,
            trace: None,
            preprocess: PreprocessArgs::default(),
            config: None,
            web: crate::web::WebArgs::default(),
        }
    }
}

/// Drives one run and writes its report and picture; returns the text `trajguide sim` prints.
pub fn run(o: &SimOptions) -> Result<String> {
    let tape = o.color.rgb();
    let trees = crate::assets::tree_for(o.color.name(), o.tree.as_deref())?;
    let light = o.light.gain();
    let sim = SimConfig {
        light,
        fps: o.fps,
        laps: o.laps,
        seconds: o.seconds,
        seed: o.seed,
        clutter: o.clutter,
        occlusion: o.occlusion,
        tape,
        ..SimConfig::default()
    };
    let sim = o.world.apply(sim)?;
    let (mut robot, _) = crate::robot::settings::read(o.config.as_deref())?;
    robot.v_max = o.speed;
    let robot = robot.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    // `teleop`: the page steers (through the guide, like any controller).
    let teleop = o.controller == "teleop";
    if teleop && o.web.web.is_none() {
        bail!("--controller teleop is steered from the page: give --web too");
    }
    let controller = match teleop {
        true => None,
        false => Some(Controller::parse(&o.controller)?),
    };
    let config = o.preprocess.config()?;
    pipeline::check_roi_fits(&config, sim.image.0, sim.image.1)?;
    if let Some(c) = &controller
        && let Some(note) = c.check(&config, &trees)?
    {
        crate::output::stderr(&format!("{note}\n"));
    }
    let mut world = World::new(track(&o.track)?, sim);
    let files: Vec<(&str, &Path)> = [
        ("--report", &o.report),
        ("--plot", &o.plot),
        ("--animation", &o.animation),
        ("--trace", &o.trace),
    ]
    .into_iter()
    .filter_map(|(flag, p)| Some((flag, p.as_deref()?)))
    .collect();
    for &(_, out) in &files {
        crate::paths::output(out)?;
    }
    let frames = o.frames.as_deref().map(|dir| ("--frames", dir));
    crate::paths::distinct_outputs(&[&files[..], frames.as_slice()].concat())?;
    if let Some(dir) = &o.frames {
        crate::paths::create_output_dir(dir)?;
    }
    let viewer = match o.web.web {
        Some(addr) => {
            let tree = trees.trees()[0].clone();
            let v = Viewer::start(
                addr,
                View {
                    config,
                    tree,
                    teleop,
                },
            )?;
            crate::output::stderr(&format!("{}\n", v.banner()));
            Some(v)
        }
        None => None,
    };
    let animation = o
        .animation
        .as_ref()
        .map(|_| RefCell::new(Animation::new(config, trees.trees()[0].clone(), o.fps)));
    let trace = o.trace.as_ref().map(|_| RefCell::new(Trace::new()));
    let bar = crate::progress::bar(1000, "sim");
    let progress = |f: f32| bar.set_position((f * 1000.0) as u64);
    let watch = Watch {
        live: viewer.as_ref(),
        animation: animation.as_ref(),
        trace: trace.as_ref(),
    };
    let (report, latency) = match &controller {
        Some(c) => c.drive_live(
            &mut world,
            (&config, &trees),
            &robot,
            progress,
            o.frames.as_deref(),
            watch,
        )?,
        None => {
            crate::controller::drive_teleop(&mut world, (&config, &trees), &robot, progress, watch)?
        }
    };
    bar.finish_and_clear();
    drop(viewer);
    if let Some(p) = &o.report {
        crate::atomic::write(p, report_json(&report, o, &world).as_bytes())?;
    }
    if let (Some(p), Some(t)) = (&o.trace, &trace) {
        t.borrow().write(p)?;
    }
    if let (Some(p), Some(a)) = (&o.animation, &animation) {
        a.borrow().write(p, &world, |w, n| {
            plot(w, &report.path[..n.min(report.path.len())])
        })?;
    }
    if let Some(p) = &o.plot {
        let mut img = plot(&world, &report.path);
        let lines = [
            format!(
                "{} on {}: {}",
                o.controller,
                o.track,
                if report.completed {
                    "lap completed"
                } else {
                    "NOT completed"
                }
            ),
            format!(
                "light {}, clutter {}, occlusion {}; mean error {:.1} cm, max {:.1} cm",
                o.light.name(),
                o.clutter,
                o.occlusion,
                100.0 * report.mean_cte_m,
                100.0 * report.max_cte_m
            ),
            "grey: track; path green (on the line) to red (10 cm off)".to_owned(),
        ];
        let refs: Vec<&str> = lines.iter().map(String::as_str).collect();
        crate::chart::caption(&mut img, &refs, [20, 20, 20]);
        crate::pictures::save_png(&img, p)?;
    }
    let mut s = String::new();
    writeln!(
        s,
        "{} on {}: {} ({} of {} laps, {:.2} m in {:.1} s, {} frames)",
        o.controller,
        o.track,
        if report.completed {
            "completed"
        } else {
            "NOT completed"
        },
        report.laps,
        o.laps,
        report.progress_m,
        report.seconds,
        report.frames
    )?;
    writeln!(
        s,
        "cross-track error mean {:.3} m, max {:.3} m; mean speed {:.2} m/s; line lost {} times",
        report.mean_cte_m, report.max_cte_m, report.mean_speed_mps, report.line_lost_events
    )?;
    if let Some(c) = report.speed_curvature_corr {
        writeln!(
            s,
            "speed vs curvature 0.5 m ahead: correlation {c:.2} (negative: slows before curves)"
        )?;
    }
    for stop in &report.stops {
        writeln!(s, "stop: {stop}")?;
    }
    if o.web.web.is_some() {
        writeln!(
            s,
            "loop step with a frame: no page open {}; a page open {}",
            Latency::describe(&latency.alone),
            Latency::describe(&latency.watched)
        )?;
    }
    Ok(s)
}

/// REPORT.json: the run's results and the conditions it ran in.
pub fn report_json(r: &Report, o: &SimOptions, world: &World) -> String {
    let mut conditions = crate::world::conditions_json(&world.config, o.speed);
    conditions["light"] = o.light.name().into();
    serde_json::json!({
        "track": track_json(&o.track, &world.track),
        "conditions": conditions,
        "completed": r.completed,
        "laps": r.laps,
        "progress_m": r.progress_m,
        "mean_cte_m": r.mean_cte_m,
        "max_cte_m": r.max_cte_m,
        "mean_speed_mps": r.mean_speed_mps,
        "speed_curvature_corr": r.speed_curvature_corr,
        "line_lost_events": r.line_lost_events,
        "line_lost": r.line_lost,
        "stops": r.stops,
        "frames": r.frames,
        "seconds": r.seconds,
    })
    .to_string()
}

/// Top view: the track in grey, the driven `path` coloured from green (on the line) to red
/// (10 cm or more off), the robot where it ends as a blue dot.
fn plot(world: &World, path: &[(f32, f32, f32)]) -> RgbImage {
    let (x0, y0, x1, y1) = world.track.bounds();
    let scale = 150.0;
    let (w, h) = (
        ((x1 - x0) * scale) as u32 + 60,
        ((y1 - y0) * scale) as u32 + 60,
    );
    // 50 px more at the top for the caption.
    let h = h + 50;
    let mut img = RgbImage::from_pixel(w.max(440), h, Rgb([255, 255, 255]));
    let w = img.width();
    let to_px = |x: f32, y: f32| {
        (
            ((x - x0) * scale) as i64 + 30,
            (h as i64 - 30) - ((y - y0) * scale) as i64,
        )
    };
    let mut dot = |x: f32, y: f32, c: Rgb<u8>, r: i64| {
        let (px, py) = to_px(x, y);
        for dy in -r..=r {
            for dx in -r..=r {
                let (qx, qy) = (px + dx, py + dy);
                if qx >= 0 && qy >= 0 && (qx as u32) < w && (qy as u32) < h {
                    img.put_pixel(qx as u32, qy as u32, c);
                }
            }
        }
    };
    for &(x, y) in world.track.points() {
        dot(x, y, Rgb([190, 190, 190]), 3);
    }
    for &(x, y, e) in path {
        let t = (e / 0.1).min(1.0);
        dot(
            x,
            y,
            Rgb([(255.0 * t) as u8, (180.0 * (1.0 - t)) as u8, 40]),
            1,
        );
    }
    if let Some(&(x, y, _)) = path.last() {
        dot(x, y, Rgb([30, 90, 230]), 6);
    }
    img
}
