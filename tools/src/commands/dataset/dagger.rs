//! `trajguide dataset dagger`: on-policy training data (DAgger, Ross et al. 2011). The
//! demonstrations only show the states an expert visits; a network that errs a little drifts
//! into states it never saw (a line at the edge of the view in a tight turn, the tape beyond an
//! occluder) and errs more. So, round by round:
//!
//! 1. **drive** the current model on tracks of every kind (gentle, hard, figure eight,
//!    S-curve) in randomised worlds (light, clutter, occlusion, gaps, vignetting, camera
//!    mount, latency, 0.3–1.2 m/s at 6, 15 or 30 fps), the line rule and the search on, so
//!    it also visits where it loses the line;
//! 2. **label** every frame it saw with the ideal expert at the pose the frame was taken from
//!    (at [`LABEL_SPEEDS`], like `dataset synth`), through the robot's own preprocessing and
//!    line rule, so rows are exactly the grids the network reads; frames taken more than
//!    [`MAX_LABEL_CTE_M`] from the line are not labelled;
//! 3. **aggregate** the rows with the demonstrations and all earlier rounds, and **retrain**
//!    the network from scratch (`train`, mirrored rows), then convert it to int8;
//! 4. **score** it on a small hard suite (unseen seeds, the robot of [`SCORE_ROBOT`]), so each
//!    round shows whether it helped.
//!
//! Files in OUTPUT: `round_N.csv` (the rows of round N), `data_N.csv` (all rows trained on),
//! `model_N.safetensors` / `model_N_i8.tgm` / `model_N_f32.tgm`, `score_robot.json` and
//! `rounds.json`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use trajguide_core::control::{LineRule, RobotConfig};
use trajguide_core::guide::{Guide, LABEL_SPEEDS};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, Preprocessor, TreeSet};
use trajguide_hal_mock::sim::render::{Look, Material};
use trajguide_hal_mock::sim::{Expert, SimConfig, World, uniform};

use crate::bounds;
use crate::controller::{Controller, with_network};
use crate::convert::{self, Precision};
use crate::suite;
use crate::synth as dataset;
use crate::train;
use crate::world::{Speed, track};

/// Options of `trajguide dataset dagger`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct DaggerOptions {
    /// Model driving the first round: mlp, cnn (shipped) or a .tgm file.
    #[arg(long, default_value = "mlp")]
    pub model: String,
    /// The demonstrations (dataset CSV, e.g. from `dataset synth`) every round's rows are
    /// added to.
    #[arg(long)]
    pub data: PathBuf,
    /// Rounds.
    #[arg(long, allow_hyphen_values = true, default_value_t = 3, value_parser = bounds::count::<usize>(1, 50))]
    pub rounds: usize,
    /// Tracks driven per round.
    #[arg(long, allow_hyphen_values = true, default_value_t = 60, value_parser = bounds::count::<usize>(1, 10_000))]
    pub tracks: usize,
    /// Rows added per round (spread evenly over the tracks' frames).
    #[arg(long, allow_hyphen_values = true, default_value_t = 20000, value_parser = bounds::count::<usize>(1, 10_000_000))]
    pub rows: usize,
    /// Seed of the first driven track (each round drives the next `tracks` seeds; the score
    /// uses 30000..).
    #[arg(long, default_value_t = 20000)]
    pub seed: u64,
    /// Architecture retrained.
    #[arg(long, value_enum, default_value_t = train::Arch::Mlp)]
    pub arch: train::Arch,
    /// Most training epochs per round.
    #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
    pub epochs: usize,
    /// Stop training after this many epochs without a better validation loss.
    #[arg(long, allow_hyphen_values = true, default_value_t = 4, value_parser = bounds::count::<usize>(1, 100_000))]
    pub patience: usize,
    /// Adam learning rate.
    #[arg(long, allow_hyphen_values = true, default_value_t = 3e-4, value_parser = bounds::positive64(1.0))]
    pub lr: f64,
    /// Seeds per cell of each round's score (kinds hard, figure8, s-curve at 0.5@6 and
    /// 1.0@15, full light), from 30000; 0 skips scoring.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = bounds::count::<usize>(0, 1000))]
    pub eval_tracks: usize,
    /// Output directory.
    #[arg(long)]
    pub output: PathBuf,
}

/// One round's score.
#[derive(Clone, Debug)]
pub struct Score {
    /// Laps completed.
    pub completed: usize,
    /// Laps driven.
    pub laps: usize,
    /// Mean cross-track error over the laps (m).
    pub mean_cte_m: f32,
}

/// Frames taken farther than this from the line (m) are not labelled.
pub const MAX_LABEL_CTE_M: f32 = 0.15;

/// What one driven track gave.
struct Collected {
    rows: Vec<String>,
    completed: bool,
}

/// The randomised world of driven track `seed`: track name, simulator, robot.
fn world_for(seed: u64) -> (String, SimConfig, RobotConfig) {
    let mut r = uniform(seed ^ 0xDA66_E500);
    let kind = ["hard", "random", "hard", "figure8", "hard", "s-curve"][(seed % 6) as usize];
    let name = match kind {
        "hard" | "random" => format!("{kind}:{seed}"),
        k => k.to_owned(),
    };
    let v_max = 0.3 + 0.9 * r();
    let fps = [6.0, 15.0, 30.0][(r() * 3.0) as usize % 3];
    let d = SimConfig::default();
    let sim = SimConfig {
        fps,
        light: 0.45 + 0.55 * r(),
        clutter: (r() * 20.0) as usize,
        occlusion: (r() * 6.0) as usize,
        gaps: if r() < 0.3 { 0.1 + 0.1 * r() } else { 0.0 },
        vignette: 0.6 * r(),
        mount: (d.mount.0 * (0.8 + 0.4 * r()), d.mount.1 * (0.8 + 0.4 * r())),
        latency_s: 0.1 * r(),
        yuyv: r() < 0.5,
        look: Look {
            material: [Material::Concrete, Material::Wood, Material::Tiles]
                [(r() * 3.0) as usize % 3],
            gradient: 0.4 * r(),
            shadows: (r() * 5.0) as usize,
            no_decoys: false,
        },
        laps: 1,
        seconds: 60.0,
        seed,
        ..d
    };
    // Drawn last, so the worlds above stay those of earlier rounds.
    let mut sim = sim;
    crate::world::draw_exposure(&mut sim, &mut r);
    let mut robot = RobotConfig::default();
    robot.v_max = v_max;
    robot.search_s = 3.0;
    (name, sim, robot)
}

/// Drives `model` on track `seed` and labels what it saw.
fn collect(model: &[u8], seed: u64, trees: &TreeSet, run: usize) -> Result<Collected> {
    let (name, sim, robot) = world_for(seed);
    let robot = robot.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut world = World::new(track(&name)?, sim);
    let config = Config::new();
    let mut at_label_speeds = RobotConfig::default();
    (at_label_speeds.v_max, at_label_speeds.w_max) = LABEL_SPEEDS;
    let labeller = Expert::new(world.track.clone(), world.pose.clone(), at_label_speeds);
    let rule = LineRule::default();
    let (w, h) = world.config.image;
    let (track, pose) = (world.track.clone(), world.pose.clone());
    with_network(model, &config, |net| {
        let mut guide: Box<Guide<_, 640, 1, 5>> = Box::new(Guide::new(
            config,
            trees.clone(),
            Follow::Index(0),
            net,
            robot,
        ));
        let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
        let mut rows = Vec::new();
        let mut record = |_: u32, rgb: &[u8]| {
            let Some(grid) = crate::pipeline::grid_of(&mut pre, rgb, (w, h), trees, &config) else {
                return;
            };
            // What the network would read: the grid after the line rule, when it sees a line.
            let (sight, kept) = rule.track(&grid, true);
            if !sight.is_seen() {
                return;
            }
            // Far from the line, the view no longer says where the robot is, and the expert's
            // label (steer towards the nearest point) is a guess: such rows teach noise.
            let (x, y, _) = pose.get();
            if track.nearest((x, y)).1 > MAX_LABEL_CTE_M {
                return;
            }
            let (l, a) = labeller.direction();
            let mut row = String::new();
            dataset::row(&mut row, &kept, l, a, run, false);
            rows.push(row);
        };
        let report = world.run(&mut *guide, &robot, |_| {}, &mut record);
        Collected {
            rows,
            completed: report.completed,
        }
    })
}

/// Evenly spaced `keep` of `rows`.
fn thin(rows: Vec<String>, keep: usize) -> Vec<String> {
    if rows.len() <= keep {
        return rows;
    }
    let n = rows.len();
    rows.into_iter()
        .enumerate()
        .filter(|(i, _)| (i + 1) * keep / n != i * keep / n)
        .map(|(_, r)| r)
        .collect()
}

/// The robot of the per-round score: the defaults with the 3 s search, without which no
/// controller passes a `hard:` hairpin (`docs/hard-worlds.md`).
pub const SCORE_ROBOT: &str = "{ \"search_s\": 3 }\n";

/// The per-round score: `model` on the small hard suite, driven by the robot in `config`
/// (a robot.json, [`SCORE_ROBOT`] in `dataset dagger`).
pub fn score(model: &Path, tracks: usize, config: &Path) -> Result<Score> {
    let o = suite::SuiteOptions {
        tracks,
        first_seed: 30_000,
        kinds: vec!["hard".into(), "figure8".into(), "s-curve".into()],
        speeds: vec![
            Speed {
                v_max: 0.5,
                fps: 6.0,
            },
            Speed {
                v_max: 1.0,
                fps: 15.0,
            },
        ],
        controllers: vec![model.display().to_string()],
        conditions: vec!["full".into()],
        config: Some(config.to_path_buf()),
        ..suite::SuiteOptions::default()
    };
    let (runs, _) = suite::runs(&o)?;
    Ok(Score {
        completed: runs.iter().filter(|r| r.completed).count(),
        laps: runs.len(),
        mean_cte_m: runs.iter().map(|r| r.mean_cte_m).sum::<f32>() / runs.len().max(1) as f32,
    })
}

fn describe(s: &Score) -> String {
    format!(
        "{}/{} laps, mean error {:.1} cm",
        s.completed,
        s.laps,
        100.0 * s.mean_cte_m
    )
}

/// Runs the command.
pub fn run(o: &DaggerOptions) -> Result<String> {
    // --rounds, --tracks, --rows and --eval-tracks are bounded as the command line is parsed
    // (`bounds`, docs/cli.md).
    let base = crate::paths::read_to_string(&o.data)?;
    // Checks the header and every row before any driving.
    crate::data::parse_at(&o.data, &base, 1024)?;
    let mut model_bytes = match Controller::parse(&o.model)? {
        Controller::Model(b) => b,
        _ => bail!("--model `{}` is not a network", o.model),
    };
    let trees = crate::assets::default_tree("yellow")?;
    // The rounds drive with the default preprocessing: a model made for other preprocessing
    // is refused before the output directory is made.
    Controller::Model(model_bytes.clone()).check(&trajguide_core::Config::new(), &trees)?;
    crate::paths::create_output_dir(&o.output)?;
    let data_dir = o.data.canonicalize()?.parent().map(Path::to_path_buf);
    if data_dir == Some(o.output.canonicalize()?) {
        bail!(
            "--output {} holds --data; choose another directory",
            o.output.display()
        );
    }
    let mut report = String::new();
    let mut rounds_json = Vec::new();
    let score_robot = o.output.join("score_robot.json");
    crate::atomic::write(&score_robot, SCORE_ROBOT.as_bytes())?;
    if o.eval_tracks > 0 {
        let p = o.output.join("model_0.tgm");
        crate::atomic::write(&p, &model_bytes)?;
        let s = score(&p, o.eval_tracks, &score_robot)?;
        crate::output::stderr(&format!("round 0 ({}): {}\n", o.model, describe(&s)));
        writeln!(report, "round 0 ({}): {}", o.model, describe(&s))?;
        rounds_json.push(serde_json::json!({
            "round": 0, "completed": s.completed, "laps": s.laps, "mean_cte_m": s.mean_cte_m,
        }));
    }
    // What every converted model records: the default preprocessing and the shipped tree.
    let settings = crate::pipeline::PreprocessArgs::default().settings()?;
    let tree_file = o.output.join("tree.json");
    crate::atomic::write(&tree_file, crate::assets::SHIPPED_TREE)?;
    let mut aggregate = base.trim_end().to_owned();
    aggregate.push('\n');
    for round in 1..=o.rounds {
        let seeds: Vec<(u64, usize)> = (0..o.tracks)
            .map(|k| {
                let seed = o.seed + ((round - 1) * o.tracks + k) as u64;
                (seed, 1_000_000 + round * 10_000 + k)
            })
            .collect();
        let bar = crate::progress::bar(seeds.len() as u64, &format!("round {round}: drive"));
        let per_track = o.rows.div_ceil(o.tracks);
        let collected = crate::parallel::map(&seeds, |&(seed, run)| {
            let c = collect(&model_bytes, seed, &trees, run);
            bar.inc(1);
            c
        })?;
        bar.finish_and_clear();
        let driven_completed = collected.iter().filter(|c| c.completed).count();
        let mut rows = Vec::new();
        for c in collected {
            rows.extend(thin(c.rows, per_track));
        }
        let header = base.lines().next().unwrap_or_default();
        let mut round_csv = format!("{header}\n");
        for r in &rows {
            round_csv.push_str(r);
            aggregate.push_str(r);
        }
        crate::atomic::write(
            &o.output.join(format!("round_{round}.csv")),
            round_csv.as_bytes(),
        )?;
        let data = o.output.join(format!("data_{round}.csv"));
        crate::atomic::write(&data, aggregate.as_bytes())?;
        crate::pipeline::Recorded::of(
            &trajguide_core::Config::new(),
            &convert::tree_name(&tree_file)?,
        )
        .write_beside(&data)?;
        let safetensors = o.output.join(format!("model_{round}.safetensors"));
        train::run(&train::Options {
            arch: o.arch,
            data: data.clone(),
            epochs: o.epochs,
            batch: 32,
            lr: o.lr,
            seed: round as u64,
            mirror: true,
            split: [72, 20, 8],
            patience: o.patience,
            max_rows: None,
            output: safetensors.clone(),
            resume: false,
            skip_empty: false,
            cosine: false,
        })?;
        let mut paths = Vec::new();
        for (precision, suffix) in [(Precision::F32, "f32"), (Precision::I8, "i8")] {
            let out = o.output.join(format!("model_{round}_{suffix}.tgm"));
            convert::convert(&convert::ConvertOptions {
                input: safetensors.clone(),
                output: out.clone(),
                precision,
                calibration: Some(data.clone()),
                tree: convert::tree_name(&tree_file)?,
                preprocess: settings,
            })?;
            paths.push(out);
        }
        model_bytes = std::fs::read(&paths[1])?;
        let line = format!(
            "round {round}: drove {} tracks ({} completed), {} new rows, {} in all",
            o.tracks,
            driven_completed,
            rows.len(),
            aggregate.lines().count() - 1
        );
        let mut entry = serde_json::json!({
            "round": round, "driven": o.tracks, "driven_completed": driven_completed,
            "new_rows": rows.len(), "rows": aggregate.lines().count() - 1,
        });
        let line = if o.eval_tracks > 0 {
            let s = score(&paths[1], o.eval_tracks, &score_robot)?;
            entry["completed"] = s.completed.into();
            entry["laps"] = s.laps.into();
            entry["mean_cte_m"] = s.mean_cte_m.into();
            format!("{line}; score {}", describe(&s))
        } else {
            line
        };
        crate::output::stderr(&format!("{line}\n"));
        writeln!(report, "{line}")?;
        rounds_json.push(entry);
        crate::atomic::write(
            &o.output.join("rounds.json"),
            serde_json::to_string_pretty(&rounds_json)?.as_bytes(),
        )?;
    }
    writeln!(
        report,
        "models in {} (model_N_i8.tgm, model_N_f32.tgm)",
        o.output.display()
    )?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_evenly_spaced_rows() {
        let rows: Vec<String> = (0..10).map(|i| i.to_string()).collect();
        assert_eq!(thin(rows.clone(), 20), rows);
        assert_eq!(thin(rows, 5), ["1", "3", "5", "7", "9"]);
    }

    #[test]
    fn driven_worlds_cover_every_kind_speed_and_condition() {
        let worlds: Vec<_> = (0..60).map(world_for).collect();
        for kind in ["hard:", "random:", "figure8", "s-curve"] {
            assert!(worlds.iter().any(|(n, _, _)| n.starts_with(kind)), "{kind}");
        }
        let speeds: Vec<f32> = worlds.iter().map(|(_, _, r)| r.v_max).collect();
        assert!(speeds.iter().all(|v| (0.3..=1.2).contains(v)));
        assert!(speeds.iter().any(|&v| v < 0.5) && speeds.iter().any(|&v| v > 1.0));
        for fps in [6.0, 15.0, 30.0] {
            assert!(worlds.iter().any(|(_, s, _)| s.fps == fps), "{fps} fps");
        }
        for (_, s, r) in &worlds {
            assert!(s.check().is_ok(), "{s:?}");
            assert!(r.validate().is_ok());
        }
        // The labeller's speeds are the default robot's, which `dataset synth` labels at.
        let d = RobotConfig::default();
        assert_eq!((d.v_max, d.w_max), LABEL_SPEEDS);
    }
}
