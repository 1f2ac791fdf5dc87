//! The closed-loop suite: completion and cross-track error of several controllers on many
//! generated tracks in several conditions — the acceptance table of the learned models, behind
//! `trajguide suite`, `transfer` and `dataset dagger`.
//!
//! Tracks are `random:SEED` for `first_seed..first_seed + tracks`; the shipped models were
//! trained on seeds 1000..1060 (`assets/README.md`), so the default 5000.. are unseen.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use trajguide_hal_mock::sim::{SimConfig, World};

use crate::assets::tree_for;
use crate::bounds;
use crate::controller::Controller;
use crate::pipeline::PreprocessArgs;
use crate::world::{
    Condition, Speed, Tape, WorldArgs, condition, kind_track, parse_speed, sim_config, track,
};

/// Options of `trajguide suite`, as the command line gives them. The command line's defaults
/// (four controllers in four conditions) are larger than [`Default`]'s (the shipped MLP in full
/// light), which callers in Rust extend.
#[derive(clap::Args, Clone, Debug)]
pub struct SuiteOptions {
    /// Tracks per condition.
    #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
    pub tracks: usize,
    /// Seed of the first track (training used 1000..1059).
    #[arg(long, default_value_t = 5000)]
    pub first_seed: u64,
    /// Track kinds: random (gentle, random:SEED), hard (hard:SEED: 0.3 m turns, a hairpin,
    /// chicanes), figure8, s-curve (one track each; the seed changes noise and objects).
    #[arg(long, value_delimiter = ',', default_value = "random", value_parser = bounds::checked(|k| kind_track(k, 0)))]
    pub kinds: Vec<String>,
    /// Speeds and frame rates, V@FPS (m/s @ frames per second); `v_max` of each run.
    #[arg(long, value_delimiter = ',', default_value = "0.5@6", value_parser = bounds::parsed(parse_speed))]
    pub speeds: Vec<Speed>,
    /// Controllers: mlp, mlp-f32, cnn, cnn-f32, baseline, expert or .tgm files.
    #[arg(long, value_delimiter = ',', default_value = "mlp,cnn,baseline,expert")]
    pub controllers: Vec<String>,
    /// Conditions: full, low, clutter, occlusion, low+occlusion, gaps, vignette,
    /// camera-high, camera-low, tilt-up, tilt-down, latency, motion-blur, exposure-drift.
    #[arg(long, value_delimiter = ',', default_value = "full,low,clutter,occlusion", value_parser = bounds::checked(condition))]
    pub conditions: Vec<String>,
    /// Damaged tape, vignetting, camera mount and latency, on top of every condition.
    #[command(flatten)]
    pub world: WorldArgs,
    /// Write every run's result (JSON).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Tape colours, each driven in every condition.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "yellow")]
    pub colors: Vec<Tape>,
    /// Tree set with a tree named after each colour (or one tree for all); default: the
    /// shipped yellow tree and the hand-made trees of the other colours.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// The robot's preprocessing (must match the models').
    #[command(flatten)]
    pub preprocess: PreprocessArgs,
    /// robot.json, the same file the robot uses (speeds, geometry, safety, line rule,
    /// search); its `motor` part is not used.
    #[arg(long)]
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
            world: WorldArgs::default(),
            colors: vec![Tape::Yellow],
            tree: None,
            preprocess: PreprocessArgs::default(),
            config: None,
        }
    }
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
    // A list naming one thing twice would count its runs twice in every cell.
    let twice = |names: &[&str], option: &str| -> Result<()> {
        match (1..names.len()).find(|&i| names[..i].contains(&names[i])) {
            Some(i) => bail!("{option}: `{}` is given twice", names[i]),
            None => Ok(()),
        }
    };
    fn strs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }
    twice(&strs(&o.controllers), "--controllers")?;
    twice(&strs(&o.conditions), "--conditions")?;
    twice(
        &o.colors.iter().map(|c| c.name()).collect::<Vec<_>>(),
        "--colors",
    )?;
    twice(&strs(&o.kinds), "--kinds")?;
    if o.first_seed.checked_add(o.tracks as u64).is_none() {
        bail!(
            "--first-seed {} with --tracks {} passes the largest seed",
            o.first_seed,
            o.tracks
        );
    }
    let config = o.preprocess.config()?;
    let (w, h) = SimConfig::default().image;
    crate::pipeline::check_roi_fits(&config, w, h)?;
    let mut colors = Vec::new();
    for &tape_name in &o.colors {
        let (name, tape) = (tape_name.name(), tape_name.rgb());
        let trees = tree_for(name, o.tree.as_deref())?;
        for (_, controller) in &controllers {
            if let Some(note) = controller.check(&config, &trees)? {
                notes.push(note);
            }
        }
        colors.push((name.to_owned(), tape, trees));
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
    let runs = crate::parallel::map(&jobs, |&(ci, k, kind, speed, c, seed)| {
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
                "track": crate::world::track_json(&n, &world.track),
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

/// The acceptance target of a cell (issue 12, `BENCHMARKS.md`): every lap completed, at a mean
/// cross-track error of at most this (m).
pub const TARGET_MEAN_CTE_M: f32 = 0.03;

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

    /// Every lap completed, at a mean error within [`TARGET_MEAN_CTE_M`].
    pub fn meets_target(&self) -> bool {
        self.completed() == self.runs.len() && self.mean_cte_m() <= TARGET_MEAN_CTE_M
    }

    /// At least as many laps as `other`, at no larger mean error.
    pub fn no_worse_than(&self, other: &Cell<'_>) -> bool {
        self.completed() >= other.completed() && self.mean_cte_m() <= other.mean_cte_m()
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

/// The acceptance summary: per controller, colour, track kind and speed (over the
/// conditions), the laps completed, the cells meeting [`Cell::meets_target`], and, when the
/// PID baseline was driven too, the cells where the controller does no worse than it
/// ([`Cell::no_worse_than`], same colour, kind, speed and condition); then each controller's
/// totals.
pub fn summary(runs: &[Run]) -> String {
    let cells = cells(runs);
    let baseline_of = |c: &Cell<'_>| {
        cells.iter().find(|b| {
            b.key.0 == "baseline"
                && (b.key.1, b.key.2, b.key.3, b.key.4) == (c.key.1, c.key.2, c.key.3, c.key.4)
        })
    };
    let has_baseline = cells.iter().any(|c| c.key.0 == "baseline");
    // (controller, colour, kind, speed) in order of first appearance, then one per controller.
    #[derive(Default)]
    struct Tally {
        laps: (usize, usize),
        met: usize,
        no_worse: usize,
        cells: usize,
    }
    // Controller, colour, kind and speed; `None` for a controller's totals.
    type Row<'a> = (&'a str, &'a str, &'a str, Option<Speed>);
    let mut rows: Vec<(Row<'_>, Tally)> = Vec::new();
    let mut add = |key, c: &Cell<'_>| {
        let i = match rows.iter().position(|(k, _)| *k == key) {
            Some(i) => i,
            None => {
                rows.push((key, Tally::default()));
                rows.len() - 1
            }
        };
        let t = &mut rows[i].1;
        t.laps.0 += c.completed();
        t.laps.1 += c.runs.len();
        t.met += usize::from(c.meets_target());
        t.no_worse += usize::from(baseline_of(c).is_some_and(|b| c.no_worse_than(b)));
        t.cells += 1;
    };
    for c in &cells {
        let (ctl, color, kind, speed, _) = c.key;
        add((ctl, color, kind, Some(speed)), c);
    }
    for c in &cells {
        add((c.key.0, "all", "", None), c);
    }
    let mut s = format!(
        "acceptance: a cell meets the target when every lap is completed at a mean error of at \
         most {:.0} cm{}\n",
        100.0 * TARGET_MEAN_CTE_M,
        if has_baseline {
            "; no worse than the baseline: as many laps, no larger mean error"
        } else {
            ""
        }
    );
    let _ = writeln!(
        s,
        "{:<12} {:<7} {:<8} {:<7} {:>9} {:>10} {:>14}",
        "controller", "colour", "track", "speed", "laps", "cells met", "no worse"
    );
    for ((ctl, color, kind, speed), t) in &rows {
        let speed = speed.map_or(String::new(), |v| v.to_string());
        let no_worse = if has_baseline {
            format!("{}/{}", t.no_worse, t.cells)
        } else {
            "-".to_owned()
        };
        let _ = writeln!(
            s,
            "{ctl:<12} {color:<7} {kind:<8} {speed:<7} {:>9} {:>10} {no_worse:>14}",
            format!("{}/{}", t.laps.0, t.laps.1),
            format!("{}/{}", t.met, t.cells),
        );
    }
    s
}

/// Runs the suite and writes its report: the text `trajguide suite` prints.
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
    let seeds = match o.tracks {
        1 => format!("1 seed ({})", o.first_seed),
        n => format!(
            "{n} seeds ({}..{})",
            o.first_seed,
            o.first_seed + n as u64 - 1
        ),
    };
    let mut s = format!(
        "{seeds} per track kind and condition, 1 lap each{}\n",
        if extra.is_empty() {
            String::new()
        } else {
            format!("; {extra}")
        }
    );
    s.push_str(&table(&runs));
    s.push_str(&summary(&runs));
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

#[cfg(test)]
mod tests {
    use super::*;

    fn run(controller: &str, condition: &'static str, completed: bool, cte_cm: f32) -> Run {
        Run {
            controller: controller.into(),
            condition,
            color: "yellow".into(),
            kind: "hard".into(),
            speed: Speed {
                v_max: 0.5,
                fps: 6.0,
            },
            seed: 0,
            completed,
            mean_cte_m: cte_cm / 100.0,
            max_cte_m: cte_cm / 100.0,
            speed_curvature_corr: None,
            stops: Vec::new(),
            details: serde_json::Value::Null,
        }
    }

    /// Counted by hand: mlp meets the target in `full` only (2.0 and 2.5 cm, both laps), not in
    /// `low` (one lap lost) nor `gaps` (3.5 cm mean); it is no worse than the baseline in
    /// `full` and `gaps` (the baseline lost a lap there), not in `low`.
    #[test]
    fn summary_counts_laps_cells_met_and_cells_no_worse_than_the_baseline() {
        let runs = [
            run("mlp", "full", true, 2.0),
            run("mlp", "full", true, 2.5),
            run("mlp", "low", true, 1.0),
            run("mlp", "low", false, 1.0),
            run("mlp", "gaps", true, 3.0),
            run("mlp", "gaps", true, 4.0),
            run("baseline", "full", true, 6.0),
            run("baseline", "full", true, 6.0),
            run("baseline", "low", true, 5.0),
            run("baseline", "low", true, 5.0),
            run("baseline", "gaps", true, 5.0),
            run("baseline", "gaps", false, 5.0),
        ];
        let s = summary(&runs);
        let row = |ctl: &str, track: &str| -> Vec<String> {
            s.lines()
                .find(|l| l.starts_with(ctl) && l.split_whitespace().nth(2) == Some(track))
                .unwrap_or_else(|| panic!("no {ctl} {track} row in\n{s}"))
                .split_whitespace()
                .map(str::to_owned)
                .collect()
        };
        assert_eq!(row("mlp", "hard")[4..], ["5/6", "1/3", "2/3"], "{s}");
        assert_eq!(row("baseline", "hard")[4..], ["5/6", "0/3", "3/3"], "{s}");
        // The totals line of each controller.
        let total = s
            .lines()
            .find(|l| l.starts_with("mlp") && l.contains(" all "))
            .unwrap();
        assert_eq!(
            total.split_whitespace().collect::<Vec<_>>()[2..],
            ["5/6", "1/3", "2/3"]
        );
        // Without the baseline, no comparison is claimed.
        let alone = summary(&runs[..6]);
        assert!(
            alone.lines().nth(2).unwrap().trim_end().ends_with('-'),
            "{alone}"
        );
    }
}
