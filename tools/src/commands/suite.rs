//! `trajguide suite`: closed-loop completion and cross-track error of several controllers on
//! many generated tracks in several conditions — the acceptance table of the learned models.
//!
//! Tracks are `random:SEED` for `first_seed..first_seed + tracks`; the shipped models were
//! trained on seeds 1000..1060 (`assets/README.md`), so the default 5000.. are unseen.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use trajguide_core::TreeSet;
use trajguide_hal_mock::sim::{SimConfig, World, tape_colour};

use super::sim::{Controller, default_tree, read_tree, track};
use crate::pipeline::PreprocessArgs;

/// A named test condition.
#[derive(Clone, Copy, Debug)]
pub struct Condition {
    /// Name.
    pub name: &'static str,
    /// Light gain.
    pub light: f32,
    /// Clutter objects.
    pub clutter: usize,
    /// Occluders across the tape.
    pub occlusion: usize,
    /// Fraction of the tape removed in gaps.
    pub gaps: f32,
    /// Lens vignetting strength.
    pub vignette: f32,
    /// Camera height and tilt, as factors of the default mount (0.5 m, 40°).
    pub mount: (f32, f32),
    /// Frame delay (s).
    pub latency_s: f32,
    /// Exposure time (s): motion blur.
    pub exposure_s: f32,
    /// Exposure drift (± fraction of the light gain).
    pub exposure_drift: f32,
}

impl Condition {
    const FULL: Condition = Condition {
        name: "full",
        light: 1.0,
        clutter: 0,
        occlusion: 0,
        gaps: 0.0,
        vignette: 0.0,
        mount: (1.0, 1.0),
        latency_s: 0.0,
        exposure_s: 0.0,
        exposure_drift: 0.0,
    };
}

/// The conditions of the acceptance tables, and the demo's.
pub const CONDITIONS: &[Condition] = &[
    Condition::FULL,
    Condition {
        name: "low",
        light: 0.45,
        ..Condition::FULL
    },
    Condition {
        name: "clutter",
        clutter: 30,
        ..Condition::FULL
    },
    Condition {
        name: "occlusion",
        occlusion: 6,
        ..Condition::FULL
    },
    Condition {
        name: "low+occlusion",
        light: 0.45,
        occlusion: 6,
        ..Condition::FULL
    },
    Condition {
        name: "gaps",
        gaps: 0.2,
        ..Condition::FULL
    },
    Condition {
        name: "vignette",
        vignette: 0.6,
        ..Condition::FULL
    },
    Condition {
        name: "camera-high",
        mount: (1.2, 1.0),
        ..Condition::FULL
    },
    Condition {
        name: "camera-low",
        mount: (0.8, 1.0),
        ..Condition::FULL
    },
    Condition {
        name: "tilt-up",
        mount: (1.0, 0.8),
        ..Condition::FULL
    },
    Condition {
        name: "tilt-down",
        mount: (1.0, 1.2),
        ..Condition::FULL
    },
    Condition {
        name: "latency",
        latency_s: 0.1,
        ..Condition::FULL
    },
    Condition {
        name: "motion-blur",
        exposure_s: 0.03,
        ..Condition::FULL
    },
    Condition {
        name: "exposure-drift",
        exposure_drift: 0.4,
        ..Condition::FULL
    },
];

/// A condition by name.
pub fn condition(name: &str) -> Result<Condition> {
    match CONDITIONS.iter().find(|c| c.name == name) {
        Some(c) => Ok(*c),
        None => bail!(
            "condition `{name}` is not one of {}",
            CONDITIONS
                .iter()
                .map(|c| c.name)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The simulator settings of a condition.
pub fn sim_config(c: &Condition, seed: u64) -> SimConfig {
    let d = SimConfig::default();
    SimConfig {
        light: c.light,
        clutter: c.clutter,
        occlusion: c.occlusion,
        gaps: c.gaps,
        vignette: c.vignette,
        mount: (d.mount.0 * c.mount.0, d.mount.1 * c.mount.1),
        latency_s: c.latency_s,
        exposure_s: c.exposure_s,
        exposure_drift: c.exposure_drift,
        seed,
        ..d
    }
}

/// The kinds of track a suite drives.
pub const KINDS: &[&str] = &["random", "hard", "figure8", "s-curve"];

/// The track of `kind` for one seed: `random:SEED` and `hard:SEED` are new tracks per seed;
/// `figure8` and `s-curve` are one track each, and the seed changes their noise and objects.
pub fn kind_track(kind: &str, seed: u64) -> Result<String> {
    Ok(match kind {
        "random" | "hard" => format!("{kind}:{seed}"),
        "figure8" | "s-curve" => kind.to_owned(),
        k => bail!("track kind `{k}` is not one of {}", KINDS.join(", ")),
    })
}

/// A speed and frame rate to drive at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Speed {
    /// `v_max` (m/s).
    pub v_max: f32,
    /// Frames per second.
    pub fps: f32,
}

impl std::fmt::Display for Speed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.v_max, self.fps)
    }
}

/// Parses `V@FPS`, e.g. `1.0@15`.
pub fn parse_speed(s: &str) -> Result<Speed> {
    let parsed = s
        .split_once('@')
        .and_then(|(v, f)| Some((v.trim().parse::<f32>().ok()?, f.trim().parse::<f32>().ok()?)));
    match parsed {
        Some((v_max, fps)) if v_max > 0.0 && v_max <= 3.0 && fps > 0.0 && fps <= 60.0 => {
            Ok(Speed { v_max, fps })
        }
        _ => bail!("speed `{s}` is not V@FPS with V in (0, 3] m/s and FPS in (0, 60]"),
    }
}

/// Options of `trajguide suite`.
#[derive(Clone, Debug)]
pub struct SuiteOptions {
    /// Tracks per condition.
    pub tracks: usize,
    /// Seed of the first track.
    pub first_seed: u64,
    /// Track kinds ([`KINDS`]).
    pub kinds: Vec<String>,
    /// Speeds and frame rates, each driven in every condition.
    pub speeds: Vec<Speed>,
    /// Controller names (see [`Controller::parse`]).
    pub controllers: Vec<String>,
    /// Condition names.
    pub conditions: Vec<String>,
    /// World options on top of every condition.
    pub world: crate::world::WorldArgs,
    /// Write every run's result here (JSON).
    pub report: Option<PathBuf>,
    /// Tape colours (yellow, blue, red, green, black); every condition runs in each.
    pub colors: Vec<String>,
    /// Tree set to follow each colour with: the tree named like the colour, or the only tree
    /// of a one-tree file. Default: the shipped yellow tree, the hand-made ones for the others.
    pub tree: Option<PathBuf>,
    /// The robot's preprocessing.
    pub preprocess: PreprocessArgs,
    /// robot.json, as on the robot (its `motor` part is not used).
    pub config: Option<PathBuf>,
}

impl Default for SuiteOptions {
    fn default() -> Self {
        SuiteOptions {
            tracks: 20,
            first_seed: 5000,
            kinds: vec!["random".into()],
            speeds: vec![Speed {
                v_max: 0.5,
                fps: 6.0,
            }],
            controllers: vec!["mlp".into()],
            conditions: vec!["full".into()],
            report: None,
            world: crate::world::WorldArgs::default(),
            colors: vec!["yellow".into()],
            tree: None,
            preprocess: PreprocessArgs::default(),
            config: None,
        }
    }
}

/// The one-tree set that follows tape of `color`: from `file`, the tree named `color` (or
/// `sim_<color>`, as in the built-in set), or its only tree; without a file, [`default_tree`].
pub fn tree_for(color: &str, file: Option<&std::path::Path>) -> Result<TreeSet> {
    let Some(path) = file else {
        return default_tree(color);
    };
    let all = read_tree(path)?;
    let tree = match all.get(color).or_else(|| all.get(&format!("sim_{color}"))) {
        Some((_, t)) => t.clone(),
        None if all.trees().len() == 1 => all.trees()[0].clone(),
        None => bail!(
            "{}: no tree named `{color}` (it has {})",
            path.display(),
            all.trees()
                .iter()
                .map(|t| t.name())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut one = TreeSet::new();
    one.push(tree).map_err(|(_, e)| anyhow::anyhow!("{e}"))?;
    Ok(one)
}

/// One run's result.
#[derive(Clone, Debug)]
pub struct Run {
    /// Controller name.
    pub controller: String,
    /// Condition name.
    pub condition: &'static str,
    /// Tape colour.
    pub color: String,
    /// Track kind.
    pub kind: String,
    /// Speed and frame rate.
    pub speed: Speed,
    /// Track seed.
    pub seed: u64,
    /// Lap completed.
    pub completed: bool,
    /// Mean cross-track error (m).
    pub mean_cte_m: f32,
    /// Largest cross-track error (m).
    pub max_cte_m: f32,
    /// Correlation of speed and curvature 0.5 m ahead (see the simulator's report).
    pub speed_curvature_corr: Option<f32>,
    /// Why it stopped, if it did.
    pub stops: Vec<String>,
    /// The track's difficulty and the run's conditions, as the report records them.
    pub details: serde_json::Value,
}

/// The world of one run: the condition at the speed's frame rate, with the world options
/// that were given on top.
pub fn world_config(o: &SuiteOptions, c: &Condition, speed: Speed, seed: u64) -> Result<SimConfig> {
    let base = SimConfig {
        fps: speed.fps,
        ..sim_config(c, seed)
    };
    o.world.apply(base)
}

/// Most runs one suite may ask for (each is one simulated drive).
pub const MAX_RUNS: usize = 1_000_000;

/// Runs every controller on every track in every condition and colour, on all cores; also
/// returns the notes of [`Controller::check`] (a model driven with another tree).
pub fn runs(o: &SuiteOptions) -> Result<(Vec<Run>, Vec<String>)> {
    let mut notes = Vec::new();
    let controllers: Vec<(String, Controller)> = o
        .controllers
        .iter()
        .map(|n| Ok((n.clone(), Controller::parse(n)?)))
        .collect::<Result<_>>()?;
    let conditions: Vec<Condition> = o
        .conditions
        .iter()
        .map(|n| condition(n))
        .collect::<Result<_>>()?;
    if o.tracks == 0 || controllers.is_empty() || conditions.is_empty() || o.colors.is_empty() {
        bail!("nothing to run: give --tracks, --controllers, --conditions and --colors");
    }
    let config = o.preprocess.config()?;
    let (w, h) = SimConfig::default().image;
    crate::pipeline::check_roi_fits(&config, w, h)?;
    let mut colors = Vec::new();
    for name in &o.colors {
        let tape = tape_colour(name).with_context(|| {
            format!("colour `{name}` is not one of yellow, blue, red, green, black")
        })?;
        let trees = tree_for(name, o.tree.as_deref())?;
        for (_, controller) in &controllers {
            if let Some(note) = controller.check(&config, &trees)? {
                notes.push(note);
            }
        }
        colors.push((name.clone(), tape, trees));
    }
    if o.kinds.is_empty() || o.speeds.is_empty() {
        bail!("nothing to run: give --kinds and --speeds");
    }
    for c in &conditions {
        world_config(o, c, o.speeds[0], o.first_seed)?;
    }
    for k in &o.kinds {
        kind_track(k, 0)?;
    }
    let (robot, _) = crate::robot::settings::read(o.config.as_deref())?;
    if let Some(p) = &o.report {
        crate::paths::output(p)?;
    }
    let runs = [
        controllers.len(),
        colors.len(),
        o.kinds.len(),
        o.speeds.len(),
        conditions.len(),
        o.tracks,
    ]
    .iter()
    .try_fold(1usize, |n, &k| n.checked_mul(k))
    .filter(|&n| n <= MAX_RUNS)
    .with_context(|| format!("more than {MAX_RUNS} runs asked for; lower --tracks"))?;
    let mut jobs = Vec::with_capacity(runs);
    for (ci, _) in controllers.iter().enumerate() {
        for k in 0..colors.len() {
            for kind in &o.kinds {
                for &speed in &o.speeds {
                    for c in &conditions {
                        for t in 0..o.tracks {
                            jobs.push((
                                ci,
                                k,
                                kind.as_str(),
                                speed,
                                *c,
                                o.first_seed.wrapping_add(t as u64),
                            ));
                        }
                    }
                }
            }
        }
    }
    let bar = crate::progress::bar(jobs.len() as u64, "suite");
    let runs = crate::workers::map(&jobs, |&(ci, k, kind, speed, c, seed)| {
        let (name, controller) = &controllers[ci];
        let (color, tape, trees) = &colors[k];
        let outcome = kind_track(kind, seed).and_then(|n| {
            let sim = SimConfig {
                tape: *tape,
                ..world_config(o, &c, speed, seed)?
            };
            let mut world = World::new(track(&n)?, sim);
            let mut robot = robot;
            robot.v_max = speed.v_max;
            let robot = robot.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
            let r = controller.drive(&mut world, (&config, trees), &robot, |_| {}, None)?;
            let details = serde_json::json!({
                "track": super::sim::track_json(&n, &world.track),
                "conditions": crate::world::conditions_json(&world.config, speed.v_max),
            });
            Ok((r, details))
        });
        bar.inc(1);
        let (r, details) = outcome.with_context(|| name.clone())?;
        Ok(Run {
            controller: name.clone(),
            condition: c.name,
            color: color.clone(),
            kind: kind.to_owned(),
            speed,
            seed,
            completed: r.completed,
            mean_cte_m: r.mean_cte_m,
            max_cte_m: r.max_cte_m,
            speed_curvature_corr: r.speed_curvature_corr,
            stops: r.stops,
            details,
        })
    });
    bar.finish_and_clear();
    notes.dedup();
    Ok((runs?, notes))
}

/// The runs of one cell of the table.
pub struct Cell<'a> {
    /// Controller, colour, track kind, speed and condition.
    pub key: (&'a str, &'a str, &'a str, Speed, &'static str),
    /// Its runs.
    pub runs: Vec<&'a Run>,
}

impl Cell<'_> {
    /// Laps completed.
    pub fn completed(&self) -> usize {
        self.runs.iter().filter(|r| r.completed).count()
    }

    /// Mean of the runs' mean cross-track errors (m).
    pub fn mean_cte_m(&self) -> f32 {
        self.runs.iter().map(|r| r.mean_cte_m).sum::<f32>() / self.runs.len() as f32
    }

    /// Largest cross-track error of any run (m).
    pub fn max_cte_m(&self) -> f32 {
        self.runs.iter().map(|r| r.max_cte_m).fold(0.0, f32::max)
    }

    /// Mean speed-curvature correlation of the runs that have one.
    pub fn speed_curvature_corr(&self) -> Option<f32> {
        let c: Vec<f32> = self
            .runs
            .iter()
            .filter_map(|r| r.speed_curvature_corr)
            .collect();
        (!c.is_empty()).then(|| c.iter().sum::<f32>() / c.len() as f32)
    }
}

/// The runs grouped by controller, colour, kind, speed and condition, in run order.
pub fn cells(runs: &[Run]) -> Vec<Cell<'_>> {
    let mut cells: Vec<Cell<'_>> = Vec::new();
    for r in runs {
        let key = (
            r.controller.as_str(),
            r.color.as_str(),
            r.kind.as_str(),
            r.speed,
            r.condition,
        );
        match cells.iter_mut().find(|c| c.key == key) {
            Some(c) => c.runs.push(r),
            None => cells.push(Cell { key, runs: vec![r] }),
        }
    }
    cells
}

/// The table: completion and mean cross-track error per controller, colour, track kind,
/// speed and condition.
pub fn table(runs: &[Run]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<12} {:<7} {:<8} {:<7} {:<14} {:>14} {:>14} {:>13} {:>6}",
        "controller",
        "colour",
        "track",
        "speed",
        "condition",
        "completed",
        "mean CTE (cm)",
        "max CTE (cm)",
        "v~k"
    );
    for cell in cells(runs) {
        let (ctl, color, kind, speed, cond) = cell.key;
        let (done, n) = (cell.completed(), cell.runs.len());
        let _ = writeln!(
            s,
            "{ctl:<12} {color:<7} {kind:<8} {:<7} {cond:<14} {:>14} {:>14.1} {:>13.1} {:>6}",
            speed.to_string(),
            format!("{done}/{n} ({:.0} %)", 100.0 * done as f32 / n as f32),
            100.0 * cell.mean_cte_m(),
            100.0 * cell.max_cte_m(),
            cell.speed_curvature_corr()
                .map_or("-".to_owned(), |c| format!("{c:.2}"))
        );
    }
    s
}

/// Runs the command.
pub fn run(o: &SuiteOptions) -> Result<String> {
    let (runs, notes) = runs(o)?;
    for note in notes {
        crate::output::stderr(&format!("{note}\n"));
    }
    if let Some(p) = &o.report {
        let json: Vec<serde_json::Value> = runs
            .iter()
            .map(|r| {
                serde_json::json!({
                    "controller": r.controller, "condition": r.condition, "color": r.color,
                    "seed": r.seed, "track": r.details["track"], "conditions": r.details["conditions"],
                    "completed": r.completed, "mean_cte_m": r.mean_cte_m,
                    "max_cte_m": r.max_cte_m, "stops": r.stops,
                    "speed_curvature_corr": r.speed_curvature_corr,
                })
            })
            .collect();
        crate::atomic::write(p, serde_json::to_string_pretty(&json)?.as_bytes())?;
    }
    let extra = o.world.describe();
    let mut s = format!(
        "{} seeds ({}..{}) per track kind and condition, 1 lap each{}\n",
        o.tracks,
        o.first_seed,
        o.first_seed + o.tracks as u64 - 1,
        if extra.is_empty() {
            String::new()
        } else {
            format!("; {extra}")
        }
    );
    s.push_str(&table(&runs));
    for r in runs.iter().filter(|r| !r.completed) {
        let _ = writeln!(
            s,
            "not completed: {} {} {} {} {}: {}",
            r.controller,
            r.color,
            r.condition,
            r.speed,
            kind_track(&r.kind, r.seed).unwrap_or_default(),
            r.stops.join("; ")
        );
    }
    Ok(s)
}
