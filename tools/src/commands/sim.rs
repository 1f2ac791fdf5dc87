//! `trajguide sim`: the closed loop in the simulated world, headless.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use image::{Rgb, RgbImage};
use trajguide_core::control::RobotConfig;
use trajguide_core::control::baseline::Baseline;
use trajguide_core::guide::{Guide, Network, Steer};
use trajguide_core::nn::{Model, fast, int8};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, TreeSet};
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{Expert, Report, SimConfig, World};

use crate::pipeline::{self, PreprocessArgs};

/// Hand-made trees for the simulator's tape colours, named `sim_<colour>` (see the file's note).
pub const SIM_TREES: &[u8] = include_bytes!("../../../assets/trees/sim_colors.json");

/// The built-in tree for a tape colour, as a one-tree set.
pub fn sim_tree(color: &str) -> Result<TreeSet> {
    let all = TreeSet::from_json(SIM_TREES).map_err(|e| anyhow::anyhow!("built-in trees: {e}"))?;
    let (_, tree) = all
        .get(&format!("sim_{color}"))
        .with_context(|| format!("no built-in tree for `{color}` tape"))?;
    let mut one = TreeSet::new();
    one.push(tree.clone())
        .map_err(|(_, e)| anyhow::anyhow!("{e}"))?;
    Ok(one)
}

/// The default tree for a tape colour: the learned, shipped one for yellow (the simulator's
/// default tape, and the tree the shipped models were trained with), the hand-made ones for the
/// other colours.
pub fn default_tree(color: &str) -> Result<TreeSet> {
    if color == "yellow" {
        return TreeSet::from_json(SHIPPED_TREE).map_err(|e| anyhow::anyhow!("shipped tree: {e}"));
    }
    sim_tree(color)
}

/// A tree file (one tree or a set).
pub fn read_tree(p: &std::path::Path) -> Result<TreeSet> {
    let b = crate::paths::read(p)?;
    TreeSet::from_json(&b).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

/// Options of `trajguide sim`.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// `oval`, `figure8`, `s-curve` or `random:SEED`.
    pub track: String,
    /// `baseline`, `expert` or a `.tgm` model.
    pub controller: String,
    /// Tree file: its tree named like the colour, or its only tree; default the shipped yellow
    /// tree or the built-in hand-made tree of the colour.
    pub tree: Option<PathBuf>,
    /// `full` or `low`.
    pub light: String,
    /// Frames per second.
    pub fps: f32,
    /// `v_max` (m/s).
    pub speed: f32,
    /// Laps.
    pub laps: u32,
    /// Time limit (s).
    pub seconds: f32,
    /// Seed of the noise.
    pub seed: u64,
    /// Clutter objects.
    pub clutter: usize,
    /// Occluders across the tape.
    pub occlusion: usize,
    /// Damaged tape, vignetting, camera mount and latency.
    pub world: crate::world::WorldArgs,
    /// REPORT.json.
    pub report: Option<PathBuf>,
    /// RUN.png.
    pub plot: Option<PathBuf>,
    /// Save the first frames here.
    pub frames: Option<PathBuf>,
    /// Tape colour name.
    pub color: String,
    /// The robot's preprocessing.
    pub preprocess: PreprocessArgs,
    /// robot.json, as on the robot (its `motor` part is not used); `speed` overrides `v_max`.
    pub config: Option<PathBuf>,
}

/// Parses a track name: `oval`, `figure8`, `s-curve`, `random:SEED` (gentle) or `hard:SEED`
/// (turns down to 0.3 m, a hairpin, chicanes; [`Track::hard`]).
pub fn track(name: &str) -> Result<Track> {
    let seed = |s: &str| -> Result<u64> {
        s.parse()
            .with_context(|| format!("track seed `{s}` is not a number"))
    };
    Ok(match name {
        "oval" => Track::oval(2.0, 1.3),
        "figure8" => Track::figure8(2.0),
        "s-curve" => Track::s_curve(2.0),
        other => match (other.strip_prefix("random:"), other.strip_prefix("hard:")) {
            (Some(s), _) => Track::random(seed(s)?, 2.0),
            (_, Some(s)) => Track::hard(seed(s)?),
            _ => bail!(
                "track `{other}` is not one of oval, figure8, s-curve, random:SEED, hard:SEED"
            ),
        },
    })
}

/// What a report says about its track: name, length and how hard it is.
pub fn track_json(name: &str, t: &Track) -> serde_json::Value {
    let round = |x: f32| (x * 1000.0).round() / 1000.0;
    serde_json::json!({
        "name": name,
        "length_m": round(t.length()),
        "min_radius_m": round(t.min_radius()),
        "sharpest_turn_deg_in_1m": round(t.sharpest_turn(1.0)),
        "longest_straight_m": round(t.longest_straight()),
    })
}

/// Runs the command.
pub fn run(o: &SimOptions) -> Result<String> {
    let Some(tape) = trajguide_hal_mock::sim::tape_colour(&o.color) else {
        bail!(
            "colour `{}` is not one of yellow, blue, red, green, black",
            o.color
        );
    };
    let trees = super::suite::tree_for(&o.color, o.tree.as_deref())?;
    let light = match o.light.as_str() {
        "full" => 1.0,
        "low" => 0.45,
        l => bail!("light `{l}` is not one of full, low"),
    };
    if !(o.fps > 0.0 && o.fps <= 60.0) {
        bail!("--fps must be in (0, 60]");
    }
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
    let controller = Controller::parse(&o.controller)?;
    let config = o.preprocess.config()?;
    pipeline::check_roi_fits(&config, sim.image.0, sim.image.1)?;
    if let Some(note) = controller.check(&config, &trees)? {
        crate::output::stderr(&format!("{note}\n"));
    }
    let mut world = World::new(track(&o.track)?, sim);
    for out in o.report.iter().chain(&o.plot) {
        crate::paths::output(out)?;
    }
    if let Some(dir) = &o.frames {
        crate::paths::create_output_dir(dir)?;
    }
    let bar = crate::progress::bar(1000, "sim");
    let report = controller.drive(
        &mut world,
        (&config, &trees),
        &robot,
        |f: f32| bar.set_position((f * 1000.0) as u64),
        o.frames.as_deref(),
    )?;
    bar.finish_and_clear();
    if let Some(p) = &o.report {
        crate::atomic::write(p, report_json(&report, o, &world).as_bytes())?;
    }
    if let Some(p) = &o.plot {
        let mut img = plot(&world, &report);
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
                o.light,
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
    Ok(s)
}

/// What steers: the baseline, the expert, or a network model (`.tgm` bytes).
#[derive(Clone, Debug)]
pub enum Controller {
    /// The PID baseline of `core`.
    Baseline,
    /// The simulator's expert (it sees the true pose).
    Expert,
    /// A `.tgm` model, run by the fast engine of its precision.
    Model(Vec<u8>),
}

/// The shipped models (see `assets/README.md`), by name.
pub const SHIPPED: &[(&str, &[u8])] = &[
    ("mlp", include_bytes!("../../../assets/models/mlp_i8.tgm")),
    (
        "mlp-f32",
        include_bytes!("../../../assets/models/mlp_f32.tgm"),
    ),
    ("cnn", include_bytes!("../../../assets/models/cnn_i8.tgm")),
    (
        "cnn-f32",
        include_bytes!("../../../assets/models/cnn_f32.tgm"),
    ),
];

/// The learned tree for the simulator's default (yellow) tape, shipped with the models.
pub const SHIPPED_TREE: &[u8] = include_bytes!("../../../assets/trees/yellow.json");

impl Controller {
    /// `baseline`, `expert`, a shipped model's name (`mlp`, `mlp-f32`, `cnn`, `cnn-f32`) or a
    /// `.tgm` path.
    pub fn parse(name: &str) -> Result<Controller> {
        Ok(match name {
            "baseline" => Controller::Baseline,
            "expert" => Controller::Expert,
            _ => match SHIPPED.iter().find(|(n, _)| *n == name) {
                Some((_, bytes)) => Controller::Model(bytes.to_vec()),
                None => {
                    let path = std::path::Path::new(name);
                    if !path.exists() {
                        bail!(
                            "controller `{name}` is not baseline, expert, mlp, mlp-f32, cnn, \
                             cnn-f32 or an existing .tgm file"
                        );
                    }
                    let bytes = crate::paths::read(path)?;
                    Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                    Controller::Model(bytes)
                }
            },
        })
    }

    /// Checks a model against the pipeline before a run: a preprocessing mismatch is an
    /// error; a model trained with another tree than the first of `trees` gives a note to
    /// print once (see [`pipeline::check_model`]).
    pub fn check(&self, config: &Config, trees: &TreeSet) -> Result<Option<String>> {
        let tree = trees.trees().first().context("the tree set is empty")?;
        match self {
            Controller::Model(bytes) => {
                let model = Model::parse(bytes).map_err(|e| anyhow::anyhow!("model: {e}"))?;
                pipeline::check_model(&model, config, tree.name())
            }
            _ => Ok(None),
        }
    }

    /// Drives `world` once with the preprocessing and trees of `pipeline`; `progress` sees
    /// the fraction done.
    pub fn drive(
        &self,
        world: &mut World,
        pipeline: (&Config, &TreeSet),
        robot: &RobotConfig,
        progress: impl FnMut(f32),
        frames: Option<&std::path::Path>,
    ) -> Result<Report> {
        let (config, trees) = pipeline;
        if trees.trees().is_empty() {
            bail!("the tree set is empty");
        }
        let run = Run {
            config,
            trees,
            robot,
            frames,
        };
        Ok(match self {
            Controller::Baseline => run.drive(world, Baseline::default(), progress),
            Controller::Expert => {
                let e = Expert::new(world.track.clone(), world.pose.clone(), *robot);
                run.drive(world, e, progress)
            }
            Controller::Model(bytes) => {
                with_network(bytes, config, |net| run.drive(world, net, progress))?
            }
        })
    }
}

/// Parses a `.tgm` model, checks it was trained with the preprocessing `config` (see
/// [`pipeline::check_model`]; the tree is not checked), and hands `f` the fast engine of its
/// precision (f32 or int8).
pub fn with_network<R>(
    bytes: &[u8],
    config: &Config,
    f: impl FnOnce(Network<'_, '_>) -> R,
) -> Result<R> {
    let e = |e: trajguide_core::nn::NnError| anyhow::anyhow!("model: {e}");
    let model = Model::parse(bytes).map_err(e)?;
    pipeline::check_model(&model, config, "")?;
    let int8 = model.is_int8();
    let mut is = vec![
        0i32;
        if int8 {
            int8::scratch_len(&model).map_err(e)?
        } else {
            0
        }
    ];
    let mut fs = vec![
        0f32;
        if int8 {
            0
        } else {
            fast::scratch_len(&model).map_err(e)?
        }
    ];
    let net = if int8 {
        Network::Int8(int8::Engine::new(&model, &mut is).map_err(e)?)
    } else {
        Network::F32(fast::Engine::new(&model, &mut fs).map_err(e)?)
    };
    Ok(f(net))
}

/// What one simulated run needs besides the world and the steering.
struct Run<'a> {
    config: &'a Config,
    trees: &'a TreeSet,
    robot: &'a RobotConfig,
    frames: Option<&'a std::path::Path>,
}

impl Run<'_> {
    fn drive<S: Steer>(&self, world: &mut World, steer: S, progress: impl FnMut(f32)) -> Report {
        let mut guide: Box<Guide<S, 640, 1, 5>> = Box::new(Guide::new(
            *self.config,
            self.trees.clone(),
            Follow::Index(0),
            steer,
            *self.robot,
        ));
        let (w, h) = world.config.image;
        let mut pre: Box<trajguide_core::Preprocessor<640, 1, 5>> = Box::default();
        let mut save = |n: u32, rgb: &[u8]| {
            // Every 6th frame (one per second at the default rate), the first 60 of them.
            let Some(dir) = self.frames.filter(|_| n.is_multiple_of(6) && n < 360) else {
                return;
            };
            if let Some(img) = RgbImage::from_raw(w as u32, h as u32, rgb.to_vec()) {
                let _ = crate::pictures::save_png(&img, &dir.join(format!("frame_{n:04}.png")));
            }
            // The grid the robot sees in that frame, through the same preprocessing.
            if let Ok(frame) =
                trajguide_core::Frame::new(rgb, w, h, trajguide_core::PixelFormat::Rgb888)
                && let Ok(out) = pre.process(&frame, &self.trees.trees()[..1], self.config)
                && let Some(grid) = out.grid(0)
            {
                let img = crate::pictures::grid_image(grid, 12);
                let _ =
                    crate::pictures::save_png(&img, &dir.join(format!("frame_{n:04}_grid.png")));
            }
        };
        world.run(&mut guide, self.robot, progress, &mut save)
    }
}

/// REPORT.json: the run's results and the conditions it ran in.
pub fn report_json(r: &Report, o: &SimOptions, world: &World) -> String {
    let mut conditions = crate::world::conditions_json(&world.config, o.speed);
    conditions["light"] = o.light.clone().into();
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

/// Top view: the track in grey, the driven path coloured from green (on the line) to red
/// (10 cm or more off).
fn plot(world: &World, r: &Report) -> RgbImage {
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
    for &(x, y, e) in &r.path {
        let t = (e / 0.1).min(1.0);
        dot(
            x,
            y,
            Rgb([(255.0 * t) as u8, (180.0 * (1.0 - t)) as u8, 40]),
            1,
        );
    }
    img
}
