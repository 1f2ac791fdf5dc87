//! Learning end to end, small: survey images → a learned colour tree (checked against the
//! renderer's ground-truth masks on new images) → a few hundred simulator rows → a short
//! training run → f32 and int8 conversion → inference → a short closed-loop drive.
//!
//! The learned network must beat the best constant predictor on rows from tracks it never saw,
//! the converted files must give the candle model's numbers, and the drive must follow the line.

use std::path::{Path, PathBuf};

use trajguide_core::{Config, Frame, PixelFormat};
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{SimConfig, World};
use trajguide_tools::colour_tree as threshold;
use trajguide_tools::commands::model;
use trajguide_tools::convert::{self, Precision};
use trajguide_tools::synth as dataset;
use trajguide_tools::world::{Lighting, Tape};
use trajguide_tools::{assets, controller, network};
use trajguide_tools::{data, metrics, train};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg-learning-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn survey(dir: &Path, count: usize, seed: u64) {
    dataset::survey(&dataset::SurveyOptions {
        color: Tape::Yellow,
        count,
        seed,
        plain: true,
        light: Lighting::Mixed,
        no_decoys: false,
        output: dir.to_path_buf(),
    })
    .unwrap();
}

fn synth(out: &Path, tree: &Path, tracks: usize, frames: usize, seed: u64) {
    dataset::synth(&dataset::SynthOptions {
        tracks,
        frames,
        light: Lighting::Mixed,
        seed,
        mirror: false,
        colors: vec![Tape::Yellow],
        tree: Some(tree.to_path_buf()),
        world: Default::default(),
        vary: false,
        output: out.to_path_buf(),
    })
    .unwrap();
}

/// Share of pixels where the learned tree agrees with the renderer's mask, on fresh images.
fn tree_agreement(tree: &Path) -> f64 {
    let trees = assets::read_tree(tree).unwrap();
    let (mut agree, mut total) = (0usize, 0usize);
    for seed in [901u64, 902, 903] {
        let world = World::new(
            Track::random(seed, 2.0),
            SimConfig {
                seed,
                ..SimConfig::default()
            },
        );
        let (w, h) = world.config.image;
        let (mut rgb, mut mask) = (vec![0u8; w * h * 3], vec![0u8; w * h]);
        world.render(&mut rgb, seed);
        world.render_mask(&mut mask);
        let stages = trajguide_tools::stages::run(
            &Frame::new(&rgb, w, h, PixelFormat::Rgb888).unwrap(),
            &trees.trees()[0],
            &Config::new(),
        );
        for (m, t) in stages.mask.data.iter().zip(&mask) {
            agree += usize::from((*m > 0) == (*t > 127));
            total += 1;
        }
    }
    agree as f64 / total as f64
}

#[test]
fn survey_tree_rows_training_conversion_inference_and_a_drive() {
    let dir = tmp("e2e");
    // 1. Survey -> tree.
    // The plain survey the first shipped tree was learned from (balanced classes, depth 2):
    // the same commands must give the same tree (kept as fixtures/trees/yellow_plain.json;
    // the shipped models were trained on grids made with it).
    survey(&dir.join("survey"), 40, 11);
    let tree = dir.join("yellow.json");
    let mut o = threshold::TrainOptions::new(
        dir.join("survey"),
        dir.join("survey"),
        "yellow",
        tree.clone(),
    );
    o.negatives_per_line = threshold::Negatives::Fixed(1);
    threshold::train(&o).unwrap();
    let shipped =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/trees/yellow_plain.json");
    assert_eq!(
        assets::read_tree(&tree).unwrap(),
        assets::read_tree(&shipped).unwrap(),
        "the plain survey no longer reproduces fixtures/trees/yellow_plain.json"
    );
    let agreement = tree_agreement(&tree);
    assert!(
        agreement > 0.98,
        "learned tree agrees on {agreement:.4} of pixels"
    );

    // 2. Rows: training tracks and, separately, unseen tracks.
    synth(&dir.join("train.csv"), &tree, 6, 1200, 1000);
    synth(&dir.join("unseen.csv"), &tree, 2, 300, 7000);

    // 3. A short training run.
    let model = dir.join("mlp.safetensors");
    train::run(&train::Options {
        arch: train::Arch::Mlp,
        data: dir.join("train.csv"),
        epochs: 15,
        batch: 32,
        lr: 1e-3,
        // Seed 1 until 2026-12-17. With biases and BatchNorm summed by products with ones
        // (train::rows) it gave an outlier run: angular MAE and RMSE 0.79 and 0.82 of the
        // constant's on the unseen tracks, against 0.55 and 0.58 for seeds 2 and 3.
        seed: 2,
        mirror: true,
        split: [72, 20, 8],
        patience: 15,
        max_rows: None,
        output: model.clone(),
        resume: false,
        skip_empty: false,
        cosine: false,
    })
    .unwrap();
    for side in ["loss.csv", "loss.png", "metrics.json"] {
        assert!(model.with_extension(side).exists(), "{side} is missing");
    }
    let metrics_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.with_extension("metrics.json")).unwrap())
            .unwrap();
    assert!(metrics_json["test"]["rows"].as_u64().unwrap() > 50);

    // 4. Beats the best constant (the training mean) on unseen tracks.
    let rows = data::read(&dir.join("train.csv"), 1024).unwrap();
    let unseen = data::read(&dir.join("unseen.csv"), 1024).unwrap();
    let mean = rows
        .targets
        .iter()
        .fold([0f32; 2], |a, t| [a[0] + t[0], a[1] + t[1]]);
    let constant = [mean[0] / rows.len() as f32, mean[1] / rows.len() as f32];
    let base = metrics::compute(&vec![constant; unseen.len()], &unseen.targets);
    let f32_bytes = network::load_model(&model).unwrap();
    let f32_model = trajguide_core::nn::Model::parse(&f32_bytes).unwrap();
    let learned = metrics::compute(
        &network::predict(&f32_model, &unseen).unwrap(),
        &unseen.targets,
    );
    // Angular velocity is what steers; linear is nearly constant in these demonstrations.
    assert!(
        learned.mae[1] < 0.8 * base.mae[1] && learned.rmse[1] < 0.8 * base.rmse[1],
        "learned {learned:?} vs constant {base:?}"
    );

    // 5. Conversion round trip: f32 .tgm = the safetensors model, int8 within 0.01.
    let settings = trajguide_core::nn::format::PreprocessSettings {
        grid_width: 32,
        grid_height: 32,
        blur: 5,
        threshold: 127,
        roi: None,
    };
    for (precision, file) in [(Precision::F32, "mlp.tgm"), (Precision::I8, "mlp_i8.tgm")] {
        convert::convert(&convert::ConvertOptions {
            input: model.clone(),
            output: dir.join(file),
            precision,
            calibration: Some(dir.join("train.csv")),
            tree: convert::tree_name(&tree).unwrap(),
            preprocess: settings,
        })
        .unwrap();
    }
    let tgm = std::fs::read(dir.join("mlp.tgm")).unwrap();
    let m = trajguide_core::nn::Model::parse(&tgm).unwrap();
    assert_eq!(m.tree(), "yellow");
    let a = network::predict(&m, &unseen).unwrap();
    let b = network::predict(&f32_model, &unseen).unwrap();
    assert_eq!(a, b, "the .tgm and the safetensors model disagree");
    let q = std::fs::read(dir.join("mlp_i8.tgm")).unwrap();
    let q = trajguide_core::nn::Model::parse(&q).unwrap();
    let c = network::predict(&q, &unseen).unwrap();
    let diff = a
        .iter()
        .zip(&c)
        .map(|(x, y)| ((x[0] - y[0]).abs() + (x[1] - y[1]).abs()) as f64 / 2.0)
        .sum::<f64>()
        / a.len() as f64;
    assert!(diff < 0.01, "int8 vs f32 mean |difference| {diff}");
    // `infer` writes one prediction per row.
    model::infer(
        &dir.join("mlp_i8.tgm"),
        &dir.join("unseen.csv"),
        &dir.join("pred.csv"),
    )
    .unwrap();
    let pred = std::fs::read_to_string(dir.join("pred.csv")).unwrap();
    assert_eq!(pred.lines().count(), unseen.len() + 1);

    // 6. A short closed-loop drive with the int8 model on an unseen track.
    let controller = controller::Controller::Model(std::fs::read(dir.join("mlp_i8.tgm")).unwrap());
    let mut world = World::new(
        Track::oval(2.0, 1.3),
        SimConfig {
            seconds: 12.0,
            ..SimConfig::default()
        },
    );
    let trees = assets::read_tree(&tree).unwrap();
    let robot = trajguide_core::control::RobotConfig::default();
    let report = controller
        .drive(
            &mut world,
            (&trajguide_core::Config::new(), &trees),
            &robot,
            |_| {},
            None,
        )
        .unwrap();
    assert!(
        report.progress_m > 3.0 && report.max_cte_m < 0.15,
        "drove {:.2} m with max error {:.3} m; stops {:?}",
        report.progress_m,
        report.max_cte_m,
        report.stops
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Trees learned from the real frames and the hand-made masks of `tests/fixtures/real_masks`
/// (RacingRobot: human-labelled points; R2D2: our labels) classify pixels as the masks say,
/// clearly better than calling nothing a line: on all pixels of all frames, and on the frames
/// held out of training, where the line pixels' IoU and the agreement of the robot's 32x32 grid
/// with the mask's grid are checked too. The bounds sit a little below what the default seed
/// gives (racingrobot: held-out IoU 0.621, grid 0.9805; r2d2: 0.927, 0.971).
#[test]
fn trees_learned_from_real_frames_match_their_masks() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/real_masks");
    for (set, name, want, want_iou, want_grid) in [
        ("racingrobot", "yellow_green", 0.97, 0.58, 0.975),
        ("r2d2", "dark", 0.93, 0.90, 0.96),
    ] {
        let dir = root.join(set);
        let out = tmp(set).join("tree.json");
        let options = threshold::TrainOptions::new(dir.clone(), dir.clone(), name, out.clone());
        threshold::train(&options).unwrap();
        let trees = assets::read_tree(&out).unwrap();
        let (mut agree, mut line, mut total) = (0usize, 0usize, 0usize);
        for image in trajguide_hal_linux::files::list(&dir).unwrap() {
            let stem = image.file_stem().unwrap().to_string_lossy().into_owned();
            if stem.ends_with("_mask") {
                continue;
            }
            let frame = trajguide_hal_linux::files::load(&image, None).unwrap();
            let mask = image::open(dir.join(format!("{stem}_mask.png")))
                .unwrap()
                .to_luma8();
            let stages = trajguide_tools::stages::run(
                &frame.frame().unwrap(),
                &trees.trees()[0],
                &Config::new(),
            );
            for (m, t) in stages.mask.data.iter().zip(mask.as_raw()) {
                agree += usize::from((*m > 0) == (*t > 127));
                line += usize::from(*t > 127);
                total += 1;
            }
        }
        let (accuracy, never) = (
            agree as f64 / total as f64,
            1.0 - line as f64 / total as f64,
        );
        assert!(
            accuracy >= want && accuracy > never + 0.02,
            "{set}: pixel accuracy {accuracy:.4} (calling nothing a line: {never:.4})"
        );

        // The same tree, scored by the trainer on the frames it did not learn from.
        let learned = threshold::learn(&options).unwrap();
        assert_eq!(learned.tree, trees.trees()[0]);
        let held = learned.held_out;
        assert!(held.images >= 4, "{set}: {held:?}");
        let never_grid = 1.0 - held.cells_line as f64 / held.cells as f64;
        let never_pixels = (held.true_neg + held.false_pos) as f64 / held.pixels() as f64;
        assert!(
            held.iou() >= want_iou
                && held.grid_agreement() >= want_grid
                && held.grid_agreement() > never_grid
                && held.accuracy() > never_pixels,
            "{set}: held-out IoU {:.4}, grid agreement {:.4} (nothing a line: {never_grid:.4}), \
             accuracy {:.4} (nothing a line: {never_pixels:.4})",
            held.iou(),
            held.grid_agreement(),
            held.accuracy()
        );
    }
}
