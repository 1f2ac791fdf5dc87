//! What steers a simulated run — the PID baseline, the simulator's expert, or a `.tgm` model
//! on the fast engine of its precision — and one drive of the closed loop in a simulated world
//! with it, through the same [`Guide`] the robot runs.

use std::cell::RefCell;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use trajguide_core::control::RobotConfig;
use trajguide_core::control::baseline::Baseline;
use trajguide_core::guide::{Guide, Network, Steer};
use trajguide_core::nn::Model;
use trajguide_core::tree::Follow;
use trajguide_core::{Config, TreeSet};
use trajguide_hal_mock::sim::{Expert, Report, World};

use crate::animation::Animation;
use crate::pipeline;
use crate::trace::Trace;
use crate::web::Viewer;
use crate::web::sim::{Latency, LiveSim, WebSteer};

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

impl Controller {
    /// `baseline`, `expert`, a shipped model's name (`mlp`, `mlp-f32`, `cnn`, `cnn-f32`) or a
    /// `.tgm` path.
    pub fn parse(name: &str) -> Result<Controller> {
        Ok(match name {
            "baseline" => Controller::Baseline,
            "expert" => Controller::Expert,
            _ => match crate::assets::shipped_model(name) {
                Some(bytes) => Controller::Model(bytes.to_vec()),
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
        self.drive_live(world, pipeline, robot, progress, frames, Watch::default())
            .map(|(report, _)| report)
    }

    /// [`Controller::drive`], watched: shown on a live view (the run is then paced to real
    /// time; its results are the same, and the step times are returned too) and recorded
    /// into an animation.
    pub fn drive_live(
        &self,
        world: &mut World,
        pipeline: (&Config, &TreeSet),
        robot: &RobotConfig,
        progress: impl FnMut(f32),
        frames: Option<&std::path::Path>,
        watch: Watch<'_>,
    ) -> Result<(Report, Latency)> {
        let config = pipeline.0;
        let run = Run::new(pipeline, robot, frames, watch)?;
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

/// Who watches a simulated run besides its report.
#[derive(Clone, Copy, Default)]
pub struct Watch<'a> {
    /// The live view.
    pub live: Option<&'a Viewer>,
    /// An animation being recorded.
    pub animation: Option<&'a RefCell<Animation>>,
    /// A trace being recorded, a row per step (`sim --trace`).
    pub trace: Option<&'a RefCell<Trace>>,
}

/// Drives `world` once steered from the page of the live view of `watch` (`sim --controller
/// teleop`, see [`WebSteer`]); refuses a `watch` without a live view.
pub fn drive_teleop(
    world: &mut World,
    pipeline: (&Config, &TreeSet),
    robot: &RobotConfig,
    progress: impl FnMut(f32),
    watch: Watch<'_>,
) -> Result<(Report, Latency)> {
    let viewer = watch
        .live
        .context("--controller teleop is steered from the page: give --web too")?;
    let run = Run::new(pipeline, robot, None, watch)?;
    Ok(run.drive(world, WebSteer::new(viewer.teleop()), progress))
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
    let mut scratch = crate::network::Scratch::for_model(&model).context("model")?;
    let net = scratch.network(&model).context("model")?;
    Ok(f(net))
}

/// What one simulated run needs besides the world and the steering.
struct Run<'a> {
    config: &'a Config,
    trees: &'a TreeSet,
    robot: &'a RobotConfig,
    frames: Option<&'a std::path::Path>,
    watch: Watch<'a>,
}

impl<'a> Run<'a> {
    /// Refuses an empty tree set, which the guide could not follow.
    fn new(
        (config, trees): (&'a Config, &'a TreeSet),
        robot: &'a RobotConfig,
        frames: Option<&'a std::path::Path>,
        watch: Watch<'a>,
    ) -> Result<Self> {
        if trees.trees().is_empty() {
            bail!("the tree set is empty");
        }
        Ok(Run {
            config,
            trees,
            robot,
            frames,
            watch,
        })
    }

    fn drive<S: Steer>(
        &self,
        world: &mut World,
        steer: S,
        mut progress: impl FnMut(f32),
    ) -> (Report, Latency) {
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
            if let Some(grid) = pipeline::grid_of(&mut pre, rgb, (w, h), self.trees, self.config) {
                let img = crate::pictures::grid_image(&grid, 12);
                let _ =
                    crate::pictures::save_png(&img, &dir.join(format!("frame_{n:04}_grid.png")));
            }
        };
        let watch = self.watch;
        if watch.live.is_none() && watch.animation.is_none() && watch.trace.is_none() {
            return (
                world.run(&mut guide, self.robot, progress, &mut save),
                Latency::default(),
            );
        }
        // The frame a step rendered: its number, and its RGB bytes when a watcher takes it.
        let rendered: RefCell<Option<(u32, Option<Vec<u8>>)>> = RefCell::new(None);
        let live_view = watch.live;
        let mut on_frame = |n: u32, rgb: &[u8]| {
            save(n, rgb);
            let wanted = live_view.is_some_and(|v| v.wants_frame())
                || watch.animation.is_some_and(|a| a.borrow().wants(n));
            *rendered.borrow_mut() = Some((n, wanted.then(|| rgb.to_vec())));
        };
        let mut live = self
            .watch
            .live
            .map(|v| LiveSim::new(v, *self.robot, (w, h)));
        let mut driven = 0;
        let report = world.run_observed(
            &mut guide,
            self.robot,
            &mut |v| {
                progress(v.progress);
                driven += 1;
                if let Some(t) = watch.trace {
                    t.borrow_mut().push(v);
                }
                let frame = rendered.borrow_mut().take();
                if let (Some(a), Some((n, Some(rgb)))) = (watch.animation, &frame) {
                    a.borrow_mut().frame(*n, rgb, (w, h), driven);
                }
                let (shown, frame) = match frame {
                    Some((_, rgb)) => (
                        true,
                        rgb.filter(|_| live_view.is_some_and(|v| v.wants_frame())),
                    ),
                    None => (false, None),
                };
                match &mut live {
                    Some(l) => l.step(v, shown, frame),
                    None => true,
                }
            },
            &mut on_frame,
        );
        (report, live.map(|l| l.latency).unwrap_or_default())
    }
}
