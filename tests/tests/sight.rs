//! The "line seen" rule (`core::control::sight`, defaults in `docs/line-rule.md`) on frames it
//! was not tuned on: real robot frames with tape, and simulated survey scenes (seeds used
//! nowhere else) with and without tape, with vignetting, shadows (dark floor patches) and
//! clutter of the tape's hue, through learned, hand-made and deliberately poor trees.

use std::path::PathBuf;

use trajguide_core::control::{LineRule, Sight};
use trajguide_core::{Config, Frame, PixelFormat, Preprocessor, TreeSet};
use trajguide_hal_mock::sim::{survey, tape_colour};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn trees(path: PathBuf) -> TreeSet {
    TreeSet::from_json(&std::fs::read(&path).unwrap()).unwrap()
}

/// The tree of `set` named `name`, as a one-tree set.
fn only(set: &TreeSet, name: &str) -> TreeSet {
    let mut one = TreeSet::new();
    one.push(set.get(name).unwrap().1.clone()).unwrap();
    one
}

fn judge(pre: &mut Preprocessor<640, 1, 5>, frame: &Frame<'_>, trees: &TreeSet) -> (Sight, u32) {
    judge_with(&LineRule::default(), pre, frame, trees)
}

fn judge_with(
    rule: &LineRule,
    pre: &mut Preprocessor<640, 1, 5>,
    frame: &Frame<'_>,
    trees: &TreeSet,
) -> (Sight, u32) {
    let out = pre.process(frame, trees.trees(), &Config::new()).unwrap();
    let grid = out.grid(0).unwrap();
    (rule.judge(grid), grid.count_ones())
}

/// Real frames of both public robots, every one showing its line. Their lines are wide in the
/// grid (the RacingRobot's painted line close to the camera, the R2D2's thick dark line in a
/// 160x120 frame) and make fat groups (elongation down to 1.55 with density 0.32, or density
/// 0.22 at elongation 1.13), which the line-shaped fallback of the defaults accepts: every
/// frame is seen.
#[test]
fn real_frames_with_tape_are_seen() {
    let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
    for (dir, tree, rule, want) in [
        ("racingrobot", "rr_line.json", LineRule::default(), 21),
        ("r2d2", "r2d2_dark.json", LineRule::default(), 21),
    ] {
        let trees = trees(root().join("fixtures/trees").join(tree));
        let (mut seen, mut total) = (0, 0);
        let files = trajguide_hal_linux::files::list(&root().join("fixtures/real_masks").join(dir));
        for image in files.unwrap() {
            if image.to_string_lossy().ends_with("_mask.png") {
                continue;
            }
            let img = trajguide_hal_linux::files::load(&image, None).unwrap();
            let (s, _) = judge_with(&rule, &mut pre, &img.frame().unwrap(), &trees);
            total += 1;
            seen += usize::from(s.is_seen());
        }
        eprintln!("{dir}: {seen} of {total} frames seen");
        assert!(
            total == 21 && seen >= want,
            "{dir}: {seen} of {total}, want {want}"
        );
    }
}

/// Rates over survey scenes of every colour: `(seen with tape, with tape, seen without tape,
/// without tape, cells set without tape)`. `tree` picks the tree for a colour.
fn rates(tree: impl Fn(&str) -> TreeSet, colors: &[&str]) -> (usize, usize, usize, usize, u32) {
    let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
    let mut r = (0, 0, 0, 0, 0);
    for &color in colors {
        let one = tree(color);
        let tape = tape_colour(color).unwrap();
        // Scene i has no tape when i % 10 == 5: 24 scenes with tape and 16 without.
        for i in (0..160).filter(|i| i % 10 < 3 || i % 10 == 5) {
            let (world, variation) = survey::Survey::new(tape, 31_337).scene(i);
            let laid = variation.unwrap().tape;
            let (w, h) = world.config.image;
            let mut mask = vec![0u8; w * h];
            world.render_mask(&mut mask);
            // Only frames that clearly show tape (at least 16 cells of the true mask's 32x32 grid
            // more than half tape), or none at all.
            if laid && true_cells(&mask, w, h) < 16 {
                continue;
            }
            let mut rgb = vec![0u8; w * h * 3];
            world.render(&mut rgb, survey::Survey::new(tape, 31_337).frame_seed(i));
            let frame = Frame::new(&rgb, w, h, PixelFormat::Rgb888).unwrap();
            let (s, ones) = judge(&mut pre, &frame, &one);
            if laid {
                r.0 += usize::from(s.is_seen());
                r.1 += 1;
                if !s.is_seen() {
                    eprintln!("{color} scene {i} with tape: {s}");
                }
            } else {
                r.2 += usize::from(s.is_seen());
                r.3 += 1;
                r.4 += ones;
                if s.is_seen() {
                    eprintln!("{color} scene {i} without tape: seen ({ones} cells)");
                }
            }
        }
    }
    eprintln!(
        "with tape {} of {} seen; without tape {} of {} seen, {} phantom cells",
        r.0, r.1, r.2, r.3, r.4
    );
    r
}

/// Cells of the 32x32 grid more than half covered by the mask.
fn true_cells(mask: &[u8], w: usize, h: usize) -> usize {
    let mut n = 0;
    for gy in 0..32 {
        for gx in 0..32 {
            let (x0, x1, y0, y1) = (
                gx * w / 32,
                (gx + 1) * w / 32,
                gy * h / 32,
                (gy + 1) * h / 32,
            );
            let on = (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| mask[y * w + x] > 0)
                .count();
            n += usize::from(2 * on > (x1 - x0) * (y1 - y0));
        }
    }
    n
}

const COLORS: [&str; 5] = ["yellow", "blue", "red", "green", "black"];

/// With the learned trees (`assets/trees/learned.json`) the line is seen on at least 99 % of
/// frames with tape and on at most 5 % of frames without (measured: 215 of 215, 1 of 80).
/// The coarser hand-made trees miss more tape and pass more phantoms (measured: 209 of 215,
/// 2 of 80): at least 95 % and at most 10 %.
#[test]
fn survey_scenes_with_and_without_tape() {
    let learned = trees(root().join("../assets/trees/learned.json"));
    let hand = trees(root().join("../assets/trees/sim_colors.json"));
    // The two sets on two threads: each renders 320 scenes.
    let (r_learned, r_hand) = std::thread::scope(|s| {
        let hand = s.spawn(|| rates(|c| only(&hand, &format!("sim_{c}")), &COLORS));
        let learned = rates(|c| only(&learned, c), &COLORS);
        (learned, hand.join().unwrap())
    });
    for (name, r, min_seen, max_phantom) in
        [("learned", r_learned, 99, 5), ("hand-made", r_hand, 95, 10)]
    {
        let (seen, with, phantom, without, _) = r;
        assert!(with >= 80 && without >= 60, "{name}: {with} {without}");
        assert!(
            seen * 100 >= with * min_seen,
            "{name}: {seen} of {with} with tape"
        );
        assert!(
            phantom * 100 <= without * max_phantom,
            "{name}: {phantom} of {without} without tape"
        );
    }
}

/// The failure of the field: a depth-1 "dark is line" tree (V <= 95) on black tape through a
/// vignetted lens floods the grid with dark corners and shadows. "Some cell set" calls every
/// one of those frames a line; the rule rejects most of them (measured: 11 of 16). The rest
/// need a better tree (`threshold train --max-depth auto`), not a cleverer rule.
#[test]
fn a_poor_dark_tree_on_tapeless_floors_is_not_taken_for_a_line() {
    let dark = TreeSet::from_json(
        br#"{"name":"dark","nodes":[{"channel":"v","le":95,"left":1,"right":2},{"line":true},{"line":false}]}"#,
    )
    .unwrap();
    let (_, _, phantom, without, cells) = rates(|_| dark.clone(), &["black"]);
    assert!(
        without >= 12 && cells > 0,
        "{without} frames, {cells} cells"
    );
    assert!(
        phantom * 100 <= without * 35,
        "{phantom} of {without} without tape seen"
    );
}
