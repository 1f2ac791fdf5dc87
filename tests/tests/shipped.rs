//! The shipped models and tree (`assets/`, built into `trajguide`): on demonstrations from
//! tracks none of them was trained on, int8 stays within 0.01 of f32 (the target in `BENCHMARKS.md`) and both beat
//! the best constant; the int8 MLP drives the demo's lap (low light, occlusions) and the int8
//! CNN a lap in full light. The shipped yellow tree finds the tape on unseen surveys in full
//! and in low light.

use trajguide_core::control::RobotConfig;
use trajguide_core::nn::Model;
use trajguide_hal_mock::sim::World;
use trajguide_hal_mock::sim::track::Track;
use trajguide_tools::colour_tree as threshold;
use trajguide_tools::synth as dataset;
use trajguide_tools::world::{self, Lighting, Tape};
use trajguide_tools::{assets, controller, network, suite};
use trajguide_tools::{data, metrics};

fn shipped(name: &str) -> &'static [u8] {
    assets::SHIPPED
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .unwrap()
}

/// One lap of `world` with the shipped model `name`.
fn drive(
    name: &str,
    world: &mut World,
    trees: &trajguide_core::TreeSet,
    robot: &RobotConfig,
) -> trajguide_hal_mock::sim::Report {
    controller::Controller::parse(name)
        .unwrap()
        .drive(
            world,
            (&trajguide_core::Config::new(), trees),
            robot,
            |_| {},
            None,
        )
        .unwrap()
}

fn unseen_rows() -> data::Rows {
    let dir = std::env::temp_dir().join(format!("tg-shipped-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tree = dir.join("yellow.json");
    std::fs::write(&tree, assets::SHIPPED_TREE).unwrap();
    let csv = dir.join("unseen.csv");
    dataset::synth(&dataset::SynthOptions {
        tracks: 2,
        frames: 400,
        light: Lighting::Mixed,
        seed: 7000,
        mirror: false,
        colors: vec![Tape::Yellow],
        tree: Some(tree),
        world: Default::default(),
        vary: false,
        output: csv.clone(),
    })
    .unwrap();
    let rows = data::read(&csv, 1024).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    rows
}

#[test]
fn shipped_models_int8_is_within_spec_of_f32_and_both_beat_a_constant() {
    let rows = unseen_rows();
    let n = rows.len() as f32;
    let mean = rows
        .targets
        .iter()
        .fold([0f32; 2], |a, t| [a[0] + t[0], a[1] + t[1]]);
    let constant = metrics::compute(&vec![[mean[0] / n, mean[1] / n]; rows.len()], &rows.targets);
    for arch in ["mlp", "cnn"] {
        let f = Model::parse(shipped(&format!("{arch}-f32"))).unwrap();
        let q = Model::parse(shipped(arch)).unwrap();
        assert!(q.is_int8() && !f.is_int8());
        assert_eq!((f.tree(), q.tree()), ("yellow", "yellow"));
        let (pf, pq) = (
            network::predict(&f, &rows).unwrap(),
            network::predict(&q, &rows).unwrap(),
        );
        let diff = pf
            .iter()
            .zip(&pq)
            .map(|(a, b)| f64::from((a[0] - b[0]).abs() + (a[1] - b[1]).abs()) / 2.0)
            .sum::<f64>()
            / rows.len() as f64;
        assert!(diff <= 0.01, "{arch}: int8 vs f32 mean |difference| {diff}");
        for (precision, p) in [("f32", &pf), ("int8", &pq)] {
            let m = metrics::compute(p, &rows.targets);
            assert!(
                m.mae[1] < 0.75 * constant.mae[1],
                "{arch} {precision}: angular MAE {} vs constant {}",
                m.mae[1],
                constant.mae[1]
            );
        }
    }
}

#[test]
fn shipped_int8_models_drive_unseen_laps() {
    let trees = assets::default_tree("yellow").unwrap();
    let robot = RobotConfig::default();
    for (name, condition, seed) in [("mlp", "low+occlusion", 9001), ("cnn", "full", 9002)] {
        let c = world::condition(condition).unwrap();
        let mut world = World::new(Track::random(seed, 2.0), world::sim_config(&c, seed));
        let report = drive(name, &mut world, &trees, &robot);
        assert!(
            report.completed && report.mean_cte_m < 0.05,
            "{name} in {condition} on random:{seed}: completed {}, mean error {:.3} m, stops {:?}",
            report.completed,
            report.mean_cte_m,
            report.stops
        );
    }
}

/// The stall of the hard-worlds issue, at twice the speed of the demonstrations: the network's
/// direction means a curvature at the speeds its demonstrations were labelled at, and the
/// guide used to scale the turn with `v_max` as well as the speed, so at 1.0 m/s the robot
/// turned half as much as the line asked, lost figure8's lobe after 2 m and stopped beside
/// it. Now the curvature is kept and only the speed scales (`core::control::law`).
#[test]
fn shipped_mlp_keeps_its_curvature_at_twice_the_speed() {
    let trees = assets::default_tree("yellow").unwrap();
    let mut robot = RobotConfig::default();
    robot.v_max = 1.0;
    for (name, track) in [
        ("figure8", Track::figure8(2.0)),
        ("s-curve", Track::s_curve(2.0)),
    ] {
        let mut world = World::new(track, world::sim_config(&world::CONDITIONS[0], 1));
        let report = drive("mlp", &mut world, &trees, &robot);
        assert!(
            report.completed && report.mean_cte_m < 0.03,
            "mlp at 1.0 m/s on {name}: completed {}, mean error {:.3} m, stops {:?}",
            report.completed,
            report.mean_cte_m,
            report.stops
        );
    }
}

/// The shipped yellow tree (`assets/trees/yellow.json`) on surveys of seeds it never saw, in
/// full and in low light: at least 95 % of the tape pixels found and at least 95 % of the
/// pixels it calls line are tape, when no clutter takes the tape's own hue. With such decoys
/// (a third of the clutter, by default) precision falls to about 90 %: a colour tree cannot
/// tell two objects of one colour apart, which is why the line rule judges shape
/// (`docs/line-rule.md`). Recall does not depend on decoys.
#[test]
fn shipped_yellow_tree_finds_the_tape_in_full_and_low_light() {
    let dir = std::env::temp_dir().join(format!("tg-tree-{}", std::process::id()));
    let tree = dir.join("yellow.json");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(&tree, assets::SHIPPED_TREE).unwrap();
    for (light, no_decoys) in [
        (Lighting::Full, true),
        (Lighting::Low, true),
        (Lighting::Low, false),
    ] {
        let images = dir.join(format!("{light:?}_{no_decoys}"));
        dataset::survey(&dataset::SurveyOptions {
            color: Tape::Yellow,
            count: 12,
            seed: 7001,
            plain: false,
            light,
            no_decoys,
            output: images.clone(),
        })
        .unwrap();
        let (sc, text) = threshold::score(&threshold::ScoreOptions {
            tree: tree.clone(),
            name: None,
            masks: images.clone(),
            images,
            blur: trajguide_core::preprocess::Blur::K5,
            binarize: 127,
            roi: None,
        })
        .unwrap();
        eprint!("{light:?}, decoys {}: {text}", !no_decoys);
        let (precision, recall) = (sc.precision().unwrap(), sc.recall().unwrap());
        assert!(recall >= 0.95, "{light:?}: recall {recall}");
        if no_decoys {
            assert!(precision >= 0.95, "{light:?}: precision {precision}");
        } else {
            assert!(
                precision >= 0.8,
                "{light:?} with decoys: precision {precision}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small version of the hard-worlds acceptance table (`BENCHMARKS.md`, "Hard worlds"), on
/// seeds the models never saw, with the 3 s search the table uses: the shipped int8 MLP at
/// 1.0 m/s and 15 fps on the S-curve under motion blur, exposure drift, 100 ms latency and
/// tape gaps, and the int8 CNN at 0.5 m/s and 6 fps under the first two. Each completes every
/// lap within 3 cm on average. (The PID baseline is not driven here: half the test's time for
/// a comparison the full table makes.)
#[test]
fn shipped_models_pass_a_small_hard_worlds_table() {
    let dir = std::env::temp_dir().join(format!("trajguide-small-table-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("robot.json");
    std::fs::write(&config, r#"{ "search_s": 3 }"#).unwrap();
    let cells = [
        ("mlp", 1.0, 15.0, "motion-blur,exposure-drift,latency,gaps"),
        ("cnn", 0.5, 6.0, "motion-blur,exposure-drift"),
    ];
    for (model, v_max, fps, conditions) in cells {
        let o = suite::SuiteOptions {
            tracks: 1,
            first_seed: 61_000,
            kinds: vec!["s-curve".into()],
            speeds: vec![world::Speed { v_max, fps }],
            controllers: vec![model.into()],
            conditions: conditions.split(',').map(str::to_owned).collect(),
            config: Some(config.clone()),
            ..suite::SuiteOptions::default()
        };
        let (runs, _) = suite::runs(&o).unwrap();
        assert_eq!(runs.len(), conditions.split(',').count());
        for r in &runs {
            assert!(
                r.completed && r.mean_cte_m <= 0.03,
                "{model} at {v_max}@{fps} in {}: completed {}, mean error {:.3} m, stops {:?}",
                r.condition,
                r.completed,
                r.mean_cte_m,
                r.stops
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The shipped MLP's suite lap on `kind` seed `seed` in `condition` at `(v_max, fps)`, with
/// the robot configuration `config` (JSON), so two runs of one world differ only in it.
fn mlp_lap(
    config: &str,
    (kind, seed): (&str, u64),
    condition: &str,
    (v_max, fps): (f32, f32),
) -> suite::Run {
    let name = format!(
        "trajguide-lap-{kind}-{seed}-{condition}-{}",
        std::process::id()
    );
    let dir = std::env::temp_dir().join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("robot.json");
    std::fs::write(&path, config).unwrap();
    let o = suite::SuiteOptions {
        tracks: 1,
        first_seed: seed,
        kinds: vec![kind.into()],
        speeds: vec![world::Speed { v_max, fps }],
        controllers: vec!["mlp".into()],
        conditions: vec![condition.into()],
        config: Some(path),
        ..suite::SuiteOptions::default()
    };
    let (mut runs, _) = suite::runs(&o).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    runs.remove(0)
}

/// The line rule's memory (`docs/line-rule.md`): on figure8 among clutter of the tape's hue
/// (30 pieces, seed 60002, 0.5 m/s at 6 fps), the shipped MLP without it steers at a piece of
/// clutter once the line runs out of view and does not finish the lap; with it, the default, it
/// finishes within 3 cm. Both runs are the same world, so the memory alone decides.
#[test]
fn the_line_rules_memory_keeps_the_mlp_on_figure8_among_clutter() {
    let run = |config| mlp_lap(config, ("figure8", 60_002), "clutter", (0.5, 6.0));
    let without = run(r#"{ "search_s": 3, "line": { "follow_cells": 0 } }"#);
    let with = run(r#"{ "search_s": 3 }"#);
    assert!(!without.completed, "without memory: {:?}", without.stops);
    assert!(
        with.completed && with.mean_cte_m <= 0.03,
        "with memory: completed {}, mean error {:.3} m, stops {:?}",
        with.completed,
        with.mean_cte_m,
        with.stops
    );
}

/// The lateral limit (`docs/hard-worlds.md`, "A lateral limit for every turn"): on a `hard:`
/// track in full light at 1.0 m/s and 15 fps (seed 60001, a tuning seed), the shipped MLP
/// without it takes the curves at full speed, lags them and runs 25 cm wide; with it, the
/// default, it stays within about 7 cm. Both runs are the same world, so the limit alone
/// decides.
#[test]
fn the_lateral_limit_keeps_the_mlp_close_to_a_hard_track_at_speed() {
    let run = |config| mlp_lap(config, ("hard", 60_001), "full", (1.0, 15.0));
    let without = run(r#"{ "search_s": 3, "lateral_accel": 0 }"#);
    let with = run(r#"{ "search_s": 3 }"#);
    assert!(
        without.max_cte_m > 0.15,
        "without the limit: largest error {:.3} m",
        without.max_cte_m
    );
    assert!(
        with.completed && with.mean_cte_m <= 0.035 && with.max_cte_m < without.max_cte_m / 2.0,
        "with the limit: completed {}, mean error {:.3} m, largest {:.3} m (without: {:.3} m), stops {:?}",
        with.completed,
        with.mean_cte_m,
        with.max_cte_m,
        without.max_cte_m,
        with.stops
    );
}
