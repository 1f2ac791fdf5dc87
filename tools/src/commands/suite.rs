//! `trajguide suite`: closed-loop completion and cross-track error of several controllers on
//! many generated tracks in several conditions — the acceptance table of the learned models.
//!
//! Tracks are `random:SEED` for `first_seed..first_seed + tracks`; the shipped models were
//! trained on seeds 1000..1060 (`assets/README.md`), so the default 5000.. are unseen.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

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
}

/// The conditions of the acceptance table, and the demo's.
pub const CONDITIONS: &[Condition] = &[
    Condition {
        name: "full",
        light: 1.0,
        clutter: 0,
        occlusion: 0,
    },
    Condition {
        name: "low",
        light: 0.45,
        clutter: 0,
        occlusion: 0,
    },
    Condition {
        name: "clutter",
        light: 1.0,
        clutter: 30,
        occlusion: 0,
    },
    Condition {
        name: "occlusion",
        light: 1.0,
        clutter: 0,
        occlusion: 6,
    },
    Condition {
        name: "low+occlusion",
        light: 0.45,
        clutter: 0,
        occlusion: 6,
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
    SimConfig {
        light: c.light,
        clutter: c.clutter,
        occlusion: c.occlusion,
        seed,
        ..SimConfig::default()
    }
}

/// Options of `trajguide suite`.
#[derive(Clone, Debug)]
pub struct SuiteOptions {
    /// Tracks per condition.
    pub tracks: usize,
    /// Seed of the first track.
    pub first_seed: u64,
    /// Controller names (see [`Controller::parse`]).
    pub controllers: Vec<String>,
    /// Condition names.
    pub conditions: Vec<String>,
    /// Lens vignetting strength added to every condition, 0..=1 (0 = none).
    pub vignette: f32,
    /// Fraction of the tape removed in gaps in every condition, 0..=0.9.
    pub gaps: f32,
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
            controllers: vec!["mlp".into()],
            conditions: vec!["full".into()],
            report: None,
            vignette: 0.0,
            gaps: 0.0,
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
    /// Track seed.
    pub seed: u64,
    /// Lap completed.
    pub completed: bool,
    /// Mean cross-track error (m).
    pub mean_cte_m: f32,
    /// Largest cross-track error (m).
    pub max_cte_m: f32,
    /// Why it stopped, if it did.
    pub stops: Vec<String>,
}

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
    let world_config = |c: &Condition, seed: u64| SimConfig {
        vignette: o.vignette,
        gaps: o.gaps,
        ..sim_config(c, seed)
    };
    world_config(&conditions[0], o.first_seed)
        .check()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (robot, _) = crate::robot::settings::read(o.config.as_deref())?;
    let mut jobs = Vec::new();
    for (ci, _) in controllers.iter().enumerate() {
        for k in 0..colors.len() {
            for c in &conditions {
                for t in 0..o.tracks {
                    jobs.push((ci, k, *c, o.first_seed + t as u64));
                }
            }
        }
    }
    let bar = crate::progress::bar(jobs.len() as u64, "suite");
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    let errors = Mutex::new(Vec::new());
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(ci, k, c, seed)) = jobs.get(i) else {
                        break;
                    };
                    let (name, controller) = &controllers[ci];
                    let (color, tape, trees) = &colors[k];
                    let outcome = track(&format!("random:{seed}")).and_then(|t| {
                        let sim = SimConfig {
                            tape: *tape,
                            ..world_config(&c, seed)
                        };
                        let mut world = World::new(t, sim);
                        controller.drive(&mut world, (&config, trees), &robot, |_| {}, None)
                    });
                    match outcome {
                        Ok(r) => results.lock().expect("no panics").push((
                            i,
                            Run {
                                controller: name.clone(),
                                condition: c.name,
                                color: color.clone(),
                                seed,
                                completed: r.completed,
                                mean_cte_m: r.mean_cte_m,
                                max_cte_m: r.max_cte_m,
                                stops: r.stops,
                            },
                        )),
                        Err(e) => errors
                            .lock()
                            .expect("no panics")
                            .push(format!("{name}: {e:#}")),
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = errors.into_inner().expect("no panics").into_iter().next() {
        bail!("{e}");
    }
    let mut results = results.into_inner().expect("no panics");
    results.sort_by_key(|r| r.0);
    notes.dedup();
    Ok((results.into_iter().map(|r| r.1).collect(), notes))
}

/// The table: completion and mean cross-track error per controller and condition.
pub fn table(runs: &[Run]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<12} {:<7} {:<14} {:>14} {:>14} {:>13}",
        "controller", "colour", "condition", "completed", "mean CTE (cm)", "max CTE (cm)"
    );
    let mut keys: Vec<(&str, &str, &str)> = Vec::new();
    for r in runs {
        let key = (r.controller.as_str(), r.color.as_str(), r.condition);
        if !keys.contains(&key) {
            keys.push(key);
        }
    }
    for (ctl, color, cond) in keys {
        let group: Vec<&Run> = runs
            .iter()
            .filter(|r| r.controller == ctl && r.color == color && r.condition == cond)
            .collect();
        let done = group.iter().filter(|r| r.completed).count();
        let mean = group.iter().map(|r| r.mean_cte_m).sum::<f32>() / group.len() as f32;
        let max = group.iter().map(|r| r.max_cte_m).fold(0.0, f32::max);
        let _ = writeln!(
            s,
            "{ctl:<12} {color:<7} {cond:<14} {:>14} {:>14.1} {:>13.1}",
            format!(
                "{done}/{} ({:.0} %)",
                group.len(),
                100.0 * done as f32 / group.len() as f32
            ),
            100.0 * mean,
            100.0 * max
        );
    }
    s
}

/// Runs the command.
pub fn run(o: &SuiteOptions) -> Result<String> {
    let (runs, notes) = runs(o)?;
    for note in notes {
        eprintln!("{note}");
    }
    if let Some(p) = &o.report {
        let json: Vec<serde_json::Value> = runs
            .iter()
            .map(|r| {
                serde_json::json!({
                    "controller": r.controller, "condition": r.condition, "color": r.color,
                    "track": r.seed, "vignette": o.vignette, "gaps": o.gaps,
                    "completed": r.completed, "mean_cte_m": r.mean_cte_m,
                    "max_cte_m": r.max_cte_m, "stops": r.stops,
                })
            })
            .collect();
        crate::atomic::write(p, serde_json::to_string_pretty(&json)?.as_bytes())?;
    }
    let mut s = format!(
        "{} tracks (random:{}..{}) per condition, 1 lap each{}\n",
        o.tracks,
        o.first_seed,
        o.first_seed + o.tracks as u64 - 1,
        if o.vignette > 0.0 || o.gaps > 0.0 {
            format!("; vignette {}, tape gaps {}", o.vignette, o.gaps)
        } else {
            String::new()
        }
    );
    s.push_str(&table(&runs));
    for r in runs.iter().filter(|r| !r.completed) {
        let _ = writeln!(
            s,
            "not completed: {} {} {} random:{}: {}",
            r.controller,
            r.color,
            r.condition,
            r.seed,
            r.stops.join("; ")
        );
    }
    Ok(s)
}
