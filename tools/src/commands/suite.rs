//! `trajguide suite`: closed-loop completion and cross-track error of several controllers on
//! many generated tracks in several conditions — the acceptance table of the learned models.
//!
//! Tracks are `random:SEED` for `first_seed..first_seed + tracks`; the shipped models were
//! trained on seeds 1000..1060 (`assets/README.md`), so the default 5000.. are unseen.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Result, bail};
use trajguide_core::control::RobotConfig;
use trajguide_hal_mock::sim::{SimConfig, World};

use super::sim::{Controller, default_tree, track};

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
}

/// One run's result.
#[derive(Clone, Debug)]
pub struct Run {
    /// Controller name.
    pub controller: String,
    /// Condition name.
    pub condition: &'static str,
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

/// Runs every controller on every track in every condition, on all cores.
pub fn runs(o: &SuiteOptions) -> Result<Vec<Run>> {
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
    if o.tracks == 0 || controllers.is_empty() || conditions.is_empty() {
        bail!("nothing to run: give --tracks, --controllers and --conditions");
    }
    let world_config = |c: &Condition, seed: u64| SimConfig {
        vignette: o.vignette,
        gaps: o.gaps,
        ..sim_config(c, seed)
    };
    world_config(&conditions[0], o.first_seed)
        .check()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let trees = default_tree("yellow")?;
    let robot = RobotConfig::default();
    let mut jobs = Vec::new();
    for (ci, _) in controllers.iter().enumerate() {
        for c in &conditions {
            for k in 0..o.tracks {
                jobs.push((ci, *c, o.first_seed + k as u64));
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
                    let Some(&(ci, c, seed)) = jobs.get(i) else {
                        break;
                    };
                    let (name, controller) = &controllers[ci];
                    let outcome = track(&format!("random:{seed}")).and_then(|t| {
                        let mut world = World::new(t, world_config(&c, seed));
                        controller.drive(&mut world, &trees, &robot, |_| {}, None)
                    });
                    match outcome {
                        Ok(r) => results.lock().expect("no panics").push((
                            i,
                            Run {
                                controller: name.clone(),
                                condition: c.name,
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
    Ok(results.into_iter().map(|r| r.1).collect())
}

/// The table: completion and mean cross-track error per controller and condition.
pub fn table(runs: &[Run]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<12} {:<14} {:>14} {:>14} {:>13}",
        "controller", "condition", "completed", "mean CTE (cm)", "max CTE (cm)"
    );
    let mut keys: Vec<(&str, &str)> = Vec::new();
    for r in runs {
        if !keys.contains(&(&r.controller, r.condition)) {
            keys.push((&r.controller, r.condition));
        }
    }
    for (ctl, cond) in keys {
        let group: Vec<&Run> = runs
            .iter()
            .filter(|r| r.controller == ctl && r.condition == cond)
            .collect();
        let done = group.iter().filter(|r| r.completed).count();
        let mean = group.iter().map(|r| r.mean_cte_m).sum::<f32>() / group.len() as f32;
        let max = group.iter().map(|r| r.max_cte_m).fold(0.0, f32::max);
        let _ = writeln!(
            s,
            "{ctl:<12} {cond:<14} {:>14} {:>14.1} {:>13.1}",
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
    let runs = runs(o)?;
    if let Some(p) = &o.report {
        let json: Vec<serde_json::Value> = runs
            .iter()
            .map(|r| {
                serde_json::json!({
                    "controller": r.controller, "condition": r.condition, "track": r.seed,
                    "vignette": o.vignette, "gaps": o.gaps, "completed": r.completed, "mean_cte_m": r.mean_cte_m,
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
            "not completed: {} {} random:{}: {}",
            r.controller,
            r.condition,
            r.seed,
            r.stops.join("; ")
        );
    }
    Ok(s)
}
