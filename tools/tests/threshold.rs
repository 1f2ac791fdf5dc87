//! `trajguide threshold train` from the command line: the region of interest, the seeded
//! held-out split, `--max-depth auto`, the scores in the JSON, and one error line (and no
//! output file) for every input that cannot work.

use std::path::{Path, PathBuf};

mod common;

use common::{assert_one_error_line, fixtures, scratch, stderr, trajguide};
use image::{GrayImage, Luma, Rgb, RgbImage};
use serde_json::Value;

/// Runs `threshold train` with `args` in `dir`; returns stdout and the written JSON.
fn train(dir: &Path, args: &[&str]) -> (String, Value) {
    let mut all = vec!["threshold", "train"];
    all.extend_from_slice(args);
    let o = trajguide(&all, dir);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    let out = args
        .iter()
        .position(|a| *a == "--output")
        .map(|i| args[i + 1])
        .unwrap();
    let json = serde_json::from_slice(&std::fs::read(dir.join(out)).unwrap()).unwrap();
    (String::from_utf8_lossy(&o.stdout).into_owned(), json)
}

fn names(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_owned())
        .collect()
}

/// A copy of the first `n` r2d2 frames and masks (160x120) in `dir/name`.
fn r2d2(dir: &Path, name: &str, n: usize) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    for i in 1..=n {
        for f in [format!("img{i}.png"), format!("img{i}_mask.png")] {
            std::fs::copy(fixtures().join("real_masks/r2d2").join(&f), out.join(&f)).unwrap();
        }
    }
    out
}

/// `n` 64x64 images of a blue vertical stripe on grey in the bottom 40 rows (the line), under a
/// wider stripe of the same blue in the top 24 rows that the masks call not line (a distractor).
fn distractor_survey(dir: &Path, n: usize) -> PathBuf {
    let out = dir.join("distractor");
    std::fs::create_dir_all(&out).unwrap();
    let blue = Rgb([30, 60, 200]);
    for i in 0..n as u32 {
        let mut img = RgbImage::from_pixel(64, 64, Rgb([128 + i as u8, 128, 120]));
        let mut mask = GrayImage::new(64, 64);
        let x0 = 20 + 3 * i;
        for y in 0..64 {
            for x in 0..64 {
                if y < 24 && x < 48 {
                    img.put_pixel(x, y, blue);
                } else if y >= 24 && (x0..x0 + 8).contains(&x) {
                    img.put_pixel(x, y, blue);
                    mask.put_pixel(x, y, Luma([255]));
                }
            }
        }
        img.save(out.join(format!("d{i}.png"))).unwrap();
        mask.save(out.join(format!("d{i}_mask.png"))).unwrap();
    }
    out
}

#[test]
fn roi_excludes_a_distractor_from_training_and_scoring() {
    let d = scratch("thr-roi");
    distractor_survey(&d, 6);
    let base = [
        "--images",
        "distractor",
        "--masks",
        "distractor",
        "--blur",
        "3",
    ];
    let (_, whole) = train(&d, &[&base[..], &["--output", "whole.json"]].concat());
    let (text, roi) = train(
        &d,
        &[&base[..], &["--roi", "0,24,64,40", "--output", "roi.json"]].concat(),
    );
    assert!(text.contains("region 64x40 at (0, 24)"), "{text}");
    let (w, r) = (&whole["training"], &roi["training"]);
    // Only the region's pixels are scored.
    assert_eq!(r["train"]["pixels"], 5 * 64 * 40, "{r}");
    assert_eq!(w["train"]["pixels"], 5 * 64 * 64, "{w}");
    assert_eq!(r["roi"], serde_json::json!([0, 24, 64, 40]));
    // With the distractor outside the region, the tape is learned and found.
    let iou = |t: &Value, split: &str| t[split]["iou"].as_f64().unwrap();
    // (The 3x3 blur mixes the stripe's edge columns with the floor: IoU 0.8.)
    assert!(iou(r, "held_out") > 0.75, "{r}");
    assert!(
        r["held_out"]["grid_agreement"].as_f64().unwrap() > 0.9,
        "{r}"
    );
    // With the distractor (more of the same blue, called not line) the tape is lost or
    // drowned in false positives.
    assert!(iou(w, "held_out") < iou(r, "held_out") - 0.3, "{w}");
    assert_ne!(whole["nodes"], roi["nodes"]);
}

#[test]
fn seeded_split_repeats_and_another_seed_differs() {
    let d = scratch("thr-seed");
    r2d2(&d, "s", 10);
    let run = |seed: &str, out: &str| {
        train(
            &d,
            &[
                "--images", "s", "--masks", "s", "--seed", seed, "--output", out,
            ],
        )
        .1
    };
    let (a, b, c) = (run("0", "a.json"), run("0", "b.json"), run("7", "c.json"));
    assert_eq!(a, b, "the same seed gave another result");
    let held = |v: &Value| names(&v["training"]["held_out"]["images"]);
    let trained = |v: &Value| names(&v["training"]["train"]["images"]);
    assert_eq!(held(&a).len(), 2, "20 % of 10 images");
    assert_eq!(trained(&a).len(), 8);
    assert_ne!(held(&a), held(&c), "seeds 0 and 7 held out the same images");
    for v in [&a, &c] {
        assert!(held(v).iter().all(|h| !trained(v).contains(h)));
    }
    // --holdout DIR: every --images file trains, the other survey is held out.
    r2d2(&d, "h", 12);
    for i in 1..=10 {
        for f in [format!("img{i}.png"), format!("img{i}_mask.png")] {
            std::fs::remove_file(d.join("h").join(f)).unwrap();
        }
    }
    let (text, v) = train(
        &d,
        &[
            "--images",
            "s",
            "--masks",
            "s",
            "--holdout",
            "h",
            "--output",
            "h.json",
        ],
    );
    assert!(text.contains("held out: all of h"), "{text}");
    assert_eq!(trained(&v).len(), 10);
    assert_eq!(held(&v), ["img11.png", "img12.png"]);
}

#[test]
fn max_depth_auto_takes_the_shallowest_depth_near_the_best_held_out_iou() {
    let d = scratch("thr-auto");
    r2d2(&d, "s", 12);
    let (text, v) = train(
        &d,
        &[
            "--images",
            "s",
            "--masks",
            "s",
            "--max-depth",
            "auto",
            "--output",
            "t.json",
        ],
    );
    let t = &v["training"];
    let trials = t["auto"].as_array().unwrap();
    assert_eq!(trials.len(), 4, "{t}");
    let ious: Vec<f64> = trials
        .iter()
        .map(|x| x["held_out_iou"].as_f64().unwrap())
        .collect();
    let best = ious.iter().cloned().fold(0.0, f64::max);
    let want = 1 + ious.iter().position(|&i| i >= best - 0.005).unwrap();
    assert!(text.contains("<- chosen"), "{text}");
    assert!(
        text.contains(&format!("of {want}, ")),
        "chose another depth than {want}: {text}"
    );
    assert!(t["depth"].as_u64().unwrap() as usize <= want);
    assert_eq!(t["max_depth"], "auto");
    // The chosen tree's held-out IoU is the one in the table.
    assert!((t["held_out"]["iou"].as_f64().unwrap() - ious[want - 1]).abs() < 1e-3);
}

/// `--negatives-per-line auto` keeps the ratio whose tree has the best held-out IoU, and
/// `threshold score` on the held-out survey gives exactly the held-out scores of training.
#[test]
fn auto_ratio_keeps_the_best_held_out_iou_and_score_agrees() {
    let d = scratch("thr-ratio");
    r2d2(&d, "s", 8);
    let held = r2d2(&d, "h", 12);
    for i in 1..8 {
        // The held-out survey is the frames training did not see.
        std::fs::remove_file(held.join(format!("img{i}.png"))).unwrap();
        std::fs::remove_file(held.join(format!("img{i}_mask.png"))).unwrap();
    }
    let (text, v) = train(
        &d,
        &[
            "--images",
            "s",
            "--masks",
            "s",
            "--holdout",
            "h",
            "--negatives-per-line",
            "auto",
            "--output",
            "t.json",
        ],
    );
    let t = &v["training"];
    let trials = t["auto"].as_array().unwrap();
    assert_eq!(trials.len(), 4, "{t}");
    // The first ratio of the best IoU (ties keep the fewer negatives).
    let iou = |x: &Value| x["held_out_iou"].as_f64().unwrap();
    let top = trials.iter().map(iou).fold(0.0, f64::max);
    let best = trials.iter().find(|x| iou(x) >= top - 1e-9).unwrap();
    assert_eq!(t["negatives"], best["negatives"], "{text}");
    assert!(text.contains("<- chosen"), "{text}");
    let o = trajguide(
        &["threshold", "score", "--tree", "t.json", "--images", "h"],
        &d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let h = &t["held_out"];
    for (key, label) in [
        ("precision", "precision"),
        ("recall", "recall"),
        ("iou", "IoU"),
    ] {
        let want = format!("{label} {:.2} %", 100.0 * h[key].as_f64().unwrap());
        assert!(out.contains(&want), "{want} not in {out}");
    }
    // A missing tree file or survey is one error line.
    assert_one_error_line(
        &[
            (
                &["threshold", "score", "--tree", "nope.json", "--images", "h"],
                "nope.json",
            ),
            (
                &["threshold", "score", "--tree", "t.json", "--images", "nope"],
                "nope: not a directory",
            ),
        ],
        &d,
    );
}

#[test]
fn scores_and_depth_are_reported() {
    let d = scratch("thr-report");
    r2d2(&d, "s", 8);
    let (text, v) = train(
        &d,
        &[
            "--images",
            "s",
            "--masks",
            "s",
            "--max-depth",
            "4",
            "--output",
            "t.json",
        ],
    );
    for head in ["accuracy", "precision", "recall", "IoU", "grid", "held-out"] {
        assert!(text.contains(head), "{head}: {text}");
    }
    let t = &v["training"];
    let depth = t["depth"].as_u64().unwrap();
    assert!(text.contains(&format!("(depth {depth} of 4,")), "{text}");
    if depth < 4 {
        // The reason names a node and what stopped it.
        assert!(
            text.contains(&format!("depth {depth} of 4: "))
                && ["pure", "no split", "pruned"]
                    .iter()
                    .any(|w| text.contains(w)),
            "{text}"
        );
    }
    for split in ["train", "held_out"] {
        for key in ["accuracy", "precision", "recall", "iou", "grid_agreement"] {
            let x = t[split][key].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&x), "{split}.{key} = {x}");
        }
    }
    // The core reads the file back, metadata and all.
    let set = trajguide_core::TreeSet::from_json(&std::fs::read(d.join("t.json")).unwrap());
    assert!(set.is_ok(), "{set:?}");
}

#[test]
fn inputs_that_cannot_work_give_one_error_line_and_no_output() {
    let d = scratch("thr-errors");
    r2d2(&d, "s", 3);
    let blank = |name: &str, w: u32, h: u32, mask: u8| {
        let dir = d.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        RgbImage::from_pixel(w, h, Rgb([90, 90, 90]))
            .save(dir.join("a.png"))
            .unwrap();
        GrayImage::from_pixel(w, h, Luma([mask]))
            .save(dir.join("a_mask.png"))
            .unwrap();
        RgbImage::from_pixel(w, h, Rgb([90, 90, 90]))
            .save(dir.join("b.png"))
            .unwrap();
        GrayImage::from_pixel(w, h, Luma([mask]))
            .save(dir.join("b_mask.png"))
            .unwrap();
    };
    blank("tiny", 4, 4, 255);
    blank("dark", 40, 40, 0);
    blank("white", 40, 40, 255);
    let wrong = r2d2(&d, "wrong", 2);
    GrayImage::new(80, 60)
        .save(wrong.join("img2_mask.png"))
        .unwrap();
    let unmasked = r2d2(&d, "unmasked", 2);
    std::fs::remove_file(unmasked.join("img1_mask.png")).unwrap();
    std::fs::create_dir_all(d.join("empty")).unwrap();
    let with = |dir: &'static str, extra: &'static [&'static str]| -> Vec<&'static str> {
        let mut v = vec![
            "threshold",
            "train",
            "--images",
            dir,
            "--masks",
            dir,
            "--output",
            "out.json",
        ];
        v.extend_from_slice(extra);
        v
    };
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (with("s", &["--max-depth", "0"]), "is not 1 to 4 or auto"),
        (with("s", &["--max-depth", "5"]), "is not 1 to 4 or auto"),
        (with("s", &["--max-depth", "deep"]), "is not 1 to 4 or auto"),
        (
            with("s", &["--negatives-per-line", "0"]),
            "is not 1 to 100 or auto",
        ),
        (
            with("s", &["--negatives-per-line", "many"]),
            "is not 1 to 100 or auto",
        ),
        (
            with("s", &["--holdout-fraction", "0"]),
            "0 is not in (0, 1)",
        ),
        (
            with("s", &["--holdout-fraction", "1"]),
            "1 is not in (0, 1)",
        ),
        (with("s", &["--roi", "1,2,3"]), "is not x,y,w,h"),
        (
            with("s", &["--roi", "100,0,100,50"]),
            ".png: region 100x50 at (100, 0) is empty or outside the 160x120 image",
        ),
        (
            with("tiny", &[]),
            ".png: a 4x4 image is smaller than the 5x5 blur",
        ),
        (
            with("wrong", &[]),
            "img2_mask.png: mask is 80x60, but its image",
        ),
        (with("wrong", &[]), "is 160x120"),
        (with("unmasked", &[]), "img1.png: no mask img1_mask.png"),
        (with("dark", &[]), "mark 0 of"),
        (with("white", &[]), "pixels as line: a tree needs both"),
        (with("empty", &[]), "no survey images"),
        (with("missing", &[]), "not a directory"),
        (
            with("s", &["--holdout", "empty"]),
            "empty: no survey images",
        ),
    ];
    let cases: Vec<(&[&str], &str)> = cases.iter().map(|(a, n)| (&a[..], *n)).collect();
    assert_one_error_line(&cases, &d);
    assert!(!d.join("out.json").exists(), "a failed run left out.json");

    // --output is one of the inputs: refused, and the input is untouched.
    let before = std::fs::read(d.join("s/img1_mask.png")).unwrap();
    for out in ["s/img1_mask.png", "s/img2.png"] {
        assert_one_error_line(
            &[(
                &[
                    "threshold",
                    "train",
                    "--images",
                    "s",
                    "--masks",
                    "s",
                    "--output",
                    out,
                ][..],
                "is also an input",
            )],
            &d,
        );
    }
    assert_eq!(std::fs::read(d.join("s/img1_mask.png")).unwrap(), before);
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().contains("tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}
