//! The simulator's camera and tape conditions, measured on real rendered pixels: vignetting,
//! tape gaps, frames without tape, motion blur, exposure drift, and the variety of survey
//! scenes.

use trajguide_hal_mock::sim::render::{Material, in_gap};
use trajguide_hal_mock::sim::survey;
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{ConfigError, SimConfig, World};

const YELLOW: [u8; 3] = [215, 225, 45];

/// The plain survey of `seed`.
fn plain(seed: u64) -> survey::Survey {
    survey::Survey {
        plain: true,
        ..survey::Survey::new(YELLOW, seed)
    }
}

fn small(config: SimConfig) -> SimConfig {
    SimConfig {
        image: (64, 48),
        noise: 0,
        ..config
    }
}

fn frame(world: &World) -> Vec<u8> {
    let (w, h) = world.config.image;
    let mut rgb = vec![0; w * h * 3];
    world.render(&mut rgb, 7);
    rgb
}

fn mask(world: &World) -> Vec<u8> {
    let (w, h) = world.config.image;
    let mut m = vec![0; w * h];
    world.render_mask(&mut m);
    m
}

/// Mean brightness of the `n` x `n` block at (`x0`, `y0`).
fn block_mean(rgb: &[u8], width: usize, x0: usize, y0: usize, n: usize) -> f32 {
    let mut sum = 0u32;
    for y in y0..y0 + n {
        for x in x0..x0 + n {
            let p = (y * width + x) * 3;
            sum += rgb[p] as u32 + rgb[p + 1] as u32 + rgb[p + 2] as u32;
        }
    }
    sum as f32 / (3 * n * n) as f32
}

#[test]
fn vignette_darkens_the_corners_and_not_the_centre() {
    let render = |vignette: f32| {
        let world = World::new(
            Track::oval(2.0, 1.3),
            small(SimConfig {
                vignette,
                ..SimConfig::default()
            }),
        );
        frame(&world)
    };
    let (plain, half, strong) = (render(0.0), render(0.5), render(1.0));
    let (w, h, n) = (64, 48, 4);
    let corners = [(0, 0), (w - n, 0), (0, h - n), (w - n, h - n)];
    for (x, y) in corners {
        let p = block_mean(&plain, w, x, y, n);
        let s = block_mean(&strong, w, x, y, n);
        let m = block_mean(&half, w, x, y, n);
        assert!(p > 60.0, "corner ({x}, {y}) is not lit to begin with: {p}");
        assert!(
            s < 0.25 * p,
            "strong vignette corner ({x}, {y}): {s} vs {p}"
        );
        assert!(
            m > 0.4 * p && m < 0.7 * p,
            "half vignette corner ({x}, {y}): {m} vs {p}"
        );
    }
    let (cx, cy) = (w / 2 - n / 2, h / 2 - n / 2);
    let (p, s) = (
        block_mean(&plain, w, cx, cy, n),
        block_mean(&strong, w, cx, cy, n),
    );
    assert!(s > 0.97 * p, "the centre darkened: {s} vs {p}");
    // Vignetting is in the lens: the ground truth does not change.
    let world = |vignette| {
        World::new(
            Track::oval(2.0, 1.3),
            small(SimConfig {
                vignette,
                ..SimConfig::default()
            }),
        )
    };
    assert_eq!(mask(&world(0.0)), mask(&world(1.0)));
}

#[test]
fn out_of_range_conditions_are_refused() {
    for v in [-0.1, 1.01, f32::NAN, f32::INFINITY] {
        let c = SimConfig {
            vignette: v,
            ..SimConfig::default()
        };
        assert!(matches!(c.check(), Err(ConfigError::Vignette(_))), "{v}");
    }
    for g in [-0.1, 0.95, f32::NAN] {
        let c = SimConfig {
            gaps: g,
            ..SimConfig::default()
        };
        assert!(matches!(c.check(), Err(ConfigError::Gaps(_))), "{g}");
    }
    for e in [-0.001, 0.11, f32::NAN] {
        let c = SimConfig {
            exposure_s: e,
            ..SimConfig::default()
        };
        assert!(matches!(c.check(), Err(ConfigError::Exposure(_))), "{e}");
    }
    for d in [-0.1, 0.61, f32::INFINITY] {
        let c = SimConfig {
            exposure_drift: d,
            ..SimConfig::default()
        };
        assert!(
            matches!(c.check(), Err(ConfigError::ExposureDrift(_))),
            "{d}"
        );
    }
    let ok = SimConfig {
        vignette: 1.0,
        gaps: 0.9,
        exposure_s: 0.1,
        exposure_drift: 0.6,
        ..SimConfig::default()
    };
    assert_eq!(ok.check(), Ok(()));
}

/// Sum of the absolute differences between horizontal neighbours: how sharp a frame is.
fn sharpness(rgb: &[u8], width: usize) -> u64 {
    rgb.chunks_exact(width * 3)
        .flat_map(|row| {
            row.windows(4)
                .step_by(3)
                .map(|p| p[0].abs_diff(p[3]) as u64)
        })
        .sum()
}

#[test]
fn motion_blur_grows_with_the_turn_rate_and_vanishes_at_rest() {
    let world = World::new(
        Track::oval(2.0, 1.3),
        SimConfig {
            image: (160, 120),
            noise: 0,
            exposure_s: 0.03,
            ..SimConfig::default()
        },
    );
    let (w, h) = world.config.image;
    let moving = |motion: (f32, f32)| {
        let mut rgb = vec![0; w * h * 3];
        world.render_moving(&mut rgb, 7, 0.0, motion);
        rgb
    };
    let sharp = frame(&world);
    // At rest an exposure sees one pose: exactly the still frame.
    assert!(world.exposure_poses(0.0, 0.0).len() == 1);
    assert!(moving((0.0, 0.0)) == sharp);
    // Turning smears the floor and the tape's edges sideways, more the faster it turns.
    let (s0, s1, s2) = (
        sharpness(&sharp, w),
        sharpness(&moving((0.0, 0.3)), w),
        sharpness(&moving((0.0, 1.5)), w),
    );
    assert!(
        s1 < s0 && s2 < s1,
        "sharpness still {s0}, w 0.3: {s1}, w 1.5: {s2}"
    );
    assert!((s2 as f64) < 0.7 * s0 as f64, "w 1.5 keeps {s2} of {s0}");
    assert_eq!(world.exposure_poses(1.0, 1.5).len(), 8);
    // The blur is the mean of the views along the motion: the tape's pixels keep its colour
    // in the mean, so the frame's mean brightness hardly moves.
    let mean = |rgb: &[u8]| rgb.iter().map(|&v| v as f64).sum::<f64>() / rgb.len() as f64;
    let blurred = moving((1.0, 1.5));
    assert!((mean(&blurred) - mean(&sharp)).abs() < 2.0);
    // Without an exposure time, motion changes nothing.
    let still = World::new(
        Track::oval(2.0, 1.3),
        SimConfig {
            exposure_s: 0.0,
            ..world.config.clone()
        },
    );
    let mut rgb = vec![0; w * h * 3];
    still.render_moving(&mut rgb, 7, 0.0, (1.0, 1.5));
    assert!(rgb == sharp);
}

#[test]
fn exposure_drift_swings_the_light_by_its_amplitude_over_its_period() {
    let world = |exposure_drift: f32| {
        World::new(
            Track::oval(2.0, 1.3),
            small(SimConfig {
                light: 0.8,
                exposure_drift,
                seed: 3,
                ..SimConfig::default()
            }),
        )
    };
    let drifting = world(0.4);
    let gains: Vec<f32> = (0..600)
        .map(|k| drifting.gain_at(k as f32 * trajguide_hal_mock::sim::DRIFT_PERIOD_S / 600.0))
        .collect();
    let (lo, hi) = gains
        .iter()
        .fold((f32::MAX, 0.0f32), |(a, b), &g| (a.min(g), b.max(g)));
    assert!(
        (hi - 0.8 * 1.4).abs() < 1e-3 && (lo - 0.8 * 0.6).abs() < 1e-3,
        "{lo}..{hi}"
    );
    let mean = gains.iter().sum::<f32>() / gains.len() as f32;
    assert!((mean - 0.8).abs() < 1e-3, "{mean}");
    // The frames follow the gain: brightest at its peak, darkest at its trough.
    let at = |t: f32| {
        let (w, h) = drifting.config.image;
        let mut rgb = vec![0; w * h * 3];
        drifting.render_moving(&mut rgb, 7, t, (0.0, 0.0));
        block_mean(&rgb, w, 0, 24, 24)
    };
    let period = trajguide_hal_mock::sim::DRIFT_PERIOD_S;
    let t_hi = gains.iter().position(|&g| g == hi).unwrap() as f32 * period / 600.0;
    let t_lo = gains.iter().position(|&g| g == lo).unwrap() as f32 * period / 600.0;
    assert!(at(t_hi) > 1.8 * at(t_lo), "{} vs {}", at(t_hi), at(t_lo));
    // No drift: the configured light at any time.
    let steady = world(0.0);
    assert!((0..50).all(|k| steady.gain_at(k as f32 * 0.37) == 0.8));
}

/// Share of the track's length (by arc) whose centre line shows no tape on the floor.
fn uncovered_share(world: &World) -> f32 {
    let t = &world.track;
    let n = t.points().len();
    let mut bare = 0.0;
    for i in 0..n {
        let step = if i + 1 < n {
            t.arc(i + 1) - t.arc(i)
        } else {
            t.length() - t.arc(i)
        };
        let (x, y) = t.points()[i];
        if !world.floor().is_tape(x, y) {
            bare += step;
        }
    }
    bare / t.length()
}

#[test]
fn gaps_remove_the_asked_share_of_tape_in_5_to_20_cm_pieces() {
    for (seed, f) in [(1u64, 0.1f32), (2, 0.3), (3, 0.6)] {
        let world = World::new(
            Track::random(seed, 1.8),
            small(SimConfig {
                gaps: f,
                seed,
                ..SimConfig::default()
            }),
        );
        let share = uncovered_share(&world);
        assert!((share - f).abs() < 0.02, "asked {f}, {share} uncovered");
        let gaps = world.floor().gaps();
        assert!(gaps.len() >= 2, "{} gaps", gaps.len());
        for &(a, b) in gaps {
            assert!((0.049..=0.201).contains(&(b - a)), "gap {a}..{b}");
        }
        // Across the whole tape width, no floor point inside a gap shows tape.
        let t = &world.track;
        for (i, &(x, y)) in t.points().iter().enumerate() {
            let s = t.arc(i);
            let inside = in_gap(gaps, s - 0.01, t.length()) && in_gap(gaps, s + 0.01, t.length());
            if !inside {
                continue;
            }
            let (q, r) = (t.points()[(i + 1) % t.points().len()], (x, y));
            let (dx, dy) = (q.0 - r.0, q.1 - r.1);
            let d = (dx * dx + dy * dy).sqrt().max(1e-6);
            for off in [-0.02, -0.01, 0.0, 0.01, 0.02] {
                let (px, py) = (x - dy / d * off, y + dx / d * off);
                assert!(!world.floor().is_tape(px, py), "tape in a gap at arc {s}");
                assert_ne!(
                    world.floor().at(px, py),
                    YELLOW,
                    "tape colour in a gap at {s}"
                );
            }
        }
    }
    let unbroken = World::new(Track::random(1, 1.8), small(SimConfig::default()));
    assert!(unbroken.floor().gaps().is_empty());
    assert!(uncovered_share(&unbroken) < 0.001);
}

#[test]
fn the_mask_marks_exactly_the_tape_coloured_pixels_with_gaps() {
    // No noise, full light, no clutter: a pixel has the tape's colour exactly when it sees tape.
    let base = SimConfig {
        image: (160, 120),
        noise: 0,
        seed: 4,
        ..SimConfig::default()
    };
    let track = Track::oval(2.0, 1.3);
    let gapped = World::new(
        track.clone(),
        SimConfig {
            gaps: 0.5,
            ..base.clone()
        },
    );
    let whole = World::new(track, base);
    let (mut fewer, mut views) = (0, 0);
    for k in 0..8 {
        let i = k * gapped.track.points().len() / 8;
        let (x, y) = gapped.track.points()[i];
        let q = gapped.track.points()[i + 5];
        let pose = (x, y, (q.1 - y).atan2(q.0 - x));
        gapped.pose.set(pose);
        whole.pose.set(pose);
        let (rgb, m) = (frame(&gapped), mask(&gapped));
        for (px, &t) in rgb.chunks_exact(3).zip(&m) {
            assert_eq!(px == YELLOW, t == 255, "mask and image disagree");
        }
        let on = |m: &[u8]| m.iter().filter(|&&v| v == 255).count();
        let full = on(&mask(&whole));
        if full > 0 {
            views += 1;
            fewer += usize::from(on(&m) < full);
        }
        // A gap never adds tape.
        for (g, w) in m.iter().zip(mask(&whole)) {
            assert!(*g <= w);
        }
    }
    assert!(
        views >= 6 && fewer >= 3,
        "{fewer} of {views} views lost tape"
    );
}

#[test]
fn no_tape_frames_have_black_masks_but_still_show_the_floor() {
    for (seed, clutter, occlusion, vignette) in [(1u64, 0, 0, 0.0), (2, 40, 6, 0.8)] {
        let config = small(SimConfig {
            seed,
            clutter,
            occlusion,
            vignette,
            ..SimConfig::default()
        });
        let with = World::new(Track::oval(2.0, 1.3), config.clone());
        let without = World::new(
            Track::oval(2.0, 1.3),
            SimConfig {
                no_tape: true,
                ..config
            },
        );
        // The same pose sees tape when there is some.
        assert!(mask(&with).contains(&255));
        assert!(mask(&without).iter().all(|&m| m == 0));
        let rgb = frame(&without);
        assert!(rgb.chunks_exact(3).all(|p| p != YELLOW));
        assert_ne!(rgb, frame(&with));
        let lo = rgb.iter().min().copied().unwrap_or(0);
        let hi = rgb.iter().max().copied().unwrap_or(0);
        assert!(hi > lo + 20, "a flat frame: {lo}..{hi}");
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

#[test]
fn plain_survey_scenes_are_the_old_ones() {
    // FNV-1a of the RGB frame and the mask of scenes 0 and 1 (seed 1, yellow), rendered by the
    // survey before it was varied.
    let old = [
        (0x7c35_1249_81df_06f0u64, 0x6fb6_a544_a7d8_e4b3u64),
        (0x1824_2197_73f8_0280, 0xca28_06ee_e858_ecd9),
    ];
    for (i, (rgb_hash, mask_hash)) in old.into_iter().enumerate() {
        let (world, v) = plain(1).scene(i);
        assert!(v.is_none());
        let (w, h) = world.config.image;
        let (mut rgb, mut m) = (vec![0; w * h * 3], vec![0; w * h]);
        world.render(&mut rgb, plain(1).frame_seed(i));
        world.render_mask(&mut m);
        assert_eq!(fnv(&rgb), rgb_hash, "scene {i} image");
        assert_eq!(fnv(&m), mask_hash, "scene {i} mask");
    }
}

#[test]
fn varied_survey_scenes_span_floors_mounts_light_and_tapeless_views() {
    let scenes: Vec<_> = (0..20)
        .map(|i| survey::Survey::new(YELLOW, 3).scene(i))
        .collect();
    let vs: Vec<survey::Variation> = scenes.iter().map(|(_, v)| v.unwrap()).collect();
    let materials: Vec<Material> = vs.iter().map(|v| v.material).collect();
    for m in [Material::Concrete, Material::Wood, Material::Tiles] {
        assert!(materials.contains(&m), "{m:?} never drawn");
    }
    let range = |f: &dyn Fn(&survey::Variation) -> f32| {
        let x: Vec<f32> = vs.iter().map(f).collect();
        (
            x.iter().copied().fold(f32::MAX, f32::min),
            x.iter().copied().fold(f32::MIN, f32::max),
        )
    };
    let (h0, h1) = range(&|v| v.mount.0);
    let (t0, t1) = range(&|v| v.mount.1);
    assert!(h0 >= 0.4 && h1 <= 0.6 && h1 - h0 > 0.1, "height {h0}..{h1}");
    assert!(t0 >= 32.0 && t1 <= 48.0 && t1 - t0 > 8.0, "tilt {t0}..{t1}");
    let (v0, v1) = range(&|v| v.vignette);
    assert!(
        v0 >= 0.0 && v1 <= 0.8 && v1 - v0 > 0.4,
        "vignette {v0}..{v1}"
    );
    let (n0, n1) = range(&|v| v.noise as f32);
    assert!(n1 - n0 >= 6.0, "noise {n0}..{n1}");
    // What was drawn is what the world was built with.
    for ((world, _), v) in scenes.iter().zip(&vs) {
        assert_eq!(world.config.look.material, v.material);
        assert_eq!(world.config.mount, v.mount);
        assert_eq!(world.config.vignette, v.vignette);
        assert_eq!(world.config.no_tape, !v.tape);
    }
    // Scenes 5 and 15 show no tape: their masks are black; the others mostly see tape.
    let mut seeing = 0;
    for (i, (world, v)) in scenes.iter().enumerate() {
        let (w, h) = world.config.image;
        let mut m = vec![0; w * h];
        world.render_mask(&mut m);
        let on = m.iter().filter(|&&p| p == 255).count();
        if i % 10 == 5 {
            assert!(!v.unwrap().tape);
            assert_eq!(on, 0, "scene {i} has tape in its mask");
        } else {
            seeing += usize::from(on > 0);
        }
    }
    assert!(seeing >= 15, "{seeing} of 18 taped scenes see tape");
    // The plain survey of the same seed keeps one floor and the old mount range.
    for i in 0..6 {
        let (world, _) = plain(3).scene(i);
        assert_eq!(world.config.look.material, Material::Concrete);
        assert_eq!(world.config.vignette, 0.0);
        assert!(!world.config.no_tape);
    }
}

#[test]
fn fixed_light_and_no_decoys_change_only_what_they_say() {
    let base = survey::Survey::new(YELLOW, 3);
    let full = survey::Survey {
        light: Some(1.0),
        ..base
    };
    let clean = survey::Survey {
        decoys: false,
        ..base
    };
    let mut differ = 0;
    for i in 0..20 {
        let (a, _) = base.scene(i);
        let (f, _) = full.scene(i);
        let (c, _) = clean.scene(i);
        assert_eq!(f.config.light, 1.0);
        assert!((0.45..=1.0).contains(&a.config.light));
        assert_eq!(
            (a.pose.get(), a.config.mount),
            (f.pose.get(), f.config.mount)
        );
        assert_eq!(a.pose.get(), c.pose.get());
        let (ma, mc) = (mask(&a), mask(&c));
        assert_eq!(ma, mc, "scene {i}: the decoys moved the tape");
        // Without decoys only the clutter's colours change: never a pixel of the tape.
        let (fa, fc) = (frame(&a), frame(&c));
        for (p, &m) in ma.iter().enumerate() {
            let same = fa[3 * p..3 * p + 3] == fc[3 * p..3 * p + 3];
            if m == 255 {
                assert!(same, "scene {i}: tape pixel {p} changed");
            }
            differ += usize::from(!same);
        }
    }
    assert!(differ > 1000, "only {differ} pixels changed without decoys");
}
