//! Closed loop in the simulator through the real `Guide::step`: the PID baseline (camera only)
//! and the expert (ground truth) each complete a lap of the default oval.

use trajguide_core::control::RobotConfig;
use trajguide_core::control::baseline::Baseline;
use trajguide_core::guide::Guide;
use trajguide_core::tree::Follow;
use trajguide_core::{Config, TreeSet};
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{Expert, SimConfig, World};

fn trees() -> TreeSet {
    trajguide_tools::assets::sim_tree("yellow").unwrap()
}

fn sim() -> SimConfig {
    SimConfig {
        image: (320, 240),
        seconds: 90.0,
        ..SimConfig::default()
    }
}

/// Drives one lap of the default oval with `steer` through the real `Guide::step`.
fn lap<S: trajguide_core::guide::Steer>(
    make: impl FnOnce(&World, RobotConfig) -> S,
) -> trajguide_hal_mock::sim::Report {
    let robot = RobotConfig::default();
    let mut world = World::new(Track::oval(2.0, 1.3), sim());
    let steer = make(&world, robot);
    let mut guide: Guide<S, 320, 1, 5> =
        Guide::new(Config::new(), trees(), Follow::Index(0), steer, robot);
    let r = world.run(&mut guide, &robot, |_| {}, &mut |_, _| {});
    eprintln!(
        "{:?}",
        (
            r.completed,
            r.seconds,
            r.mean_cte_m,
            r.max_cte_m,
            r.mean_speed_mps,
            &r.stops
        )
    );
    r
}

#[test]
fn baseline_completes_a_lap_of_the_oval() {
    let r = lap(|_, _| Baseline::default());
    assert!(
        r.completed,
        "baseline did not finish: {:?}",
        (r.progress_m, r.max_cte_m, &r.stops)
    );
    assert!(
        r.mean_cte_m < 0.1,
        "mean cross-track error {}",
        r.mean_cte_m
    );
}

#[test]
fn expert_completes_a_lap_of_the_oval() {
    let r = lap(|w, robot| Expert::new(w.track.clone(), w.pose.clone(), robot));
    assert!(
        r.completed,
        "expert did not finish: {:?}",
        (r.progress_m, r.max_cte_m, &r.stops)
    );
    assert!(
        r.mean_cte_m < 0.05,
        "mean cross-track error {}",
        r.mean_cte_m
    );
}

#[test]
fn a_human_like_expert_still_completes_the_lap() {
    let r = lap(|w, robot| {
        let mut e = Expert::new(w.track.clone(), w.pose.clone(), robot);
        e.reaction_s = 0.25;
        e.noise = 0.1;
        e
    });
    assert!(r.completed, "{:?}", (r.progress_m, r.max_cte_m));
    let crisp = lap(|w, robot| Expert::new(w.track.clone(), w.pose.clone(), robot));
    assert!(
        r.mean_cte_m > crisp.mean_cte_m,
        "delay and noise must cost accuracy"
    );
}

/// The survey mask marks exactly the pixels that show tape.
#[test]
fn survey_mask_matches_the_rendered_tape() {
    use trajguide_hal_mock::sim::tape_colour;
    let blue = tape_colour("blue").unwrap();
    let cfg = SimConfig {
        tape: blue,
        noise: 0,
        clutter: 10,
        occlusion: 3,
        image: (320, 240),
        ..SimConfig::default()
    };
    let world = World::new(Track::oval(2.0, 1.3), cfg);
    let (mut rgb, mut mask) = (vec![0u8; 320 * 240 * 3], vec![0u8; 320 * 240]);
    world.render(&mut rgb, 1);
    world.render_mask(&mut mask);
    let tape_pixels = mask.iter().filter(|&&m| m == 255).count();
    assert!(
        tape_pixels > 1000,
        "the start view shows the tape ({tape_pixels} pixels)"
    );
    for (m, px) in mask.iter().zip(rgb.chunks_exact(3)) {
        assert_eq!(*m == 255, px == blue, "mask and image disagree at {px:?}");
    }
}

/// YUYV frames with latency, on wood in a light gradient with shadows: the baseline still laps.
#[test]
fn baseline_laps_with_yuyv_latency_wood_and_shadows() {
    use trajguide_hal_mock::sim::render::{Look, Material};
    let robot = RobotConfig::default();
    let cfg = SimConfig {
        yuyv: true,
        latency_s: 0.08,
        look: Look {
            material: Material::Wood,
            gradient: 0.4,
            shadows: 6,
            no_decoys: false,
        },
        ..sim()
    };
    let mut world = World::new(Track::s_curve(2.0), cfg);
    let mut guide: Guide<Baseline, 320, 1, 5> = Guide::new(
        Config::new(),
        trees(),
        Follow::Index(0),
        Baseline::default(),
        robot,
    );
    let r = world.run(&mut guide, &robot, |_| {}, &mut |_, _| {});
    assert!(r.completed, "{:?}", (r.progress_m, r.max_cte_m, &r.stops));
}

/// A latency longer than the frame period (200 ms at 15 fps): frames arrive late but keep
/// arriving, each with its capture time. (The camera once held one frame in flight, so every
/// capture replaced the one before it became available and the robot never saw a frame.)
#[test]
fn frames_keep_coming_when_the_latency_exceeds_the_frame_period() {
    let robot = RobotConfig::default();
    let cfg = SimConfig {
        fps: 15.0,
        latency_s: 0.2,
        ..sim()
    };
    let mut world = World::new(Track::s_curve(2.0), cfg);
    let mut guide: Guide<Baseline, 320, 1, 5> = Guide::new(
        Config::new(),
        trees(),
        Follow::Index(0),
        Baseline::default(),
        robot,
    );
    let r = world.run(&mut guide, &robot, |_| {}, &mut |_, _| {});
    assert!(r.completed, "{:?}", (r.progress_m, r.max_cte_m, &r.stops));
}

#[test]
fn yuyv_conversion_round_trips_through_the_core_decoder() {
    let rgb: Vec<u8> = (0..64 * 3).map(|i| ((i * 37) % 256) as u8).collect();
    let mut yuyv = vec![0u8; 64 * 2];
    trajguide_hal_mock::sim::rgb_to_yuyv(&rgb, &mut yuyv);
    // Grey pixels survive to within the rounding of 8-bit limited range.
    let grey = vec![128u8; 6];
    let mut m = vec![0u8; 4];
    trajguide_hal_mock::sim::rgb_to_yuyv(&grey, &mut m);
    let back = trajguide_core::preprocess::color::yuv_to_rgb(m[0], m[1], m[3]);
    assert!(
        back.iter().all(|&c| (c as i32 - 128).abs() <= 1),
        "{back:?}"
    );
}

/// A robot the guide has stopped for good ends its run after `STOPPED_END_S`, not at the time
/// limit, and the run says why it stopped. Without the search, the expert stops at the first
/// hairpin of `hard:40000` (the line leaves the camera's view, `docs/hard-worlds.md`).
#[test]
fn a_run_ends_once_the_robot_has_stayed_stopped() {
    let robot = RobotConfig::default();
    let mut world = World::new(Track::hard(40_000), sim());
    let expert = Expert::new(world.track.clone(), world.pose.clone(), robot);
    let mut guide: Guide<Expert, 320, 1, 5> =
        Guide::new(Config::new(), trees(), Follow::Index(0), expert, robot);
    let r = world.run(&mut guide, &robot, |_| {}, &mut |_, _| {});
    assert!(!r.completed);
    let stop: f32 = r.stops[0].split(' ').next().unwrap().parse().unwrap();
    assert!(r.stops[0].contains("line lost"), "{:?}", r.stops);
    let ended = stop + trajguide_hal_mock::sim::STOPPED_END_S;
    assert!(
        r.seconds > ended - 1.0 && r.seconds < ended + 1.0,
        "stopped at {stop} s, ended at {} s",
        r.seconds
    );
}

/// The expert brakes for a hairpin it has not reached yet (`Expert::curve_ahead_m`): at
/// 1.0 m/s and 15 fps it completes `hard:50000`, whose 0.3 m hairpin it used to enter at
/// speed and leave the line in, and it drives slower where the track ahead curves.
#[test]
fn the_expert_slows_before_a_hairpin_and_completes_a_hard_track_at_1_m_s() {
    let mut robot = RobotConfig::default();
    robot.v_max = 1.0;
    robot.search_s = 3.0;
    let mut world = World::new(Track::hard(50000), SimConfig { fps: 15.0, ..sim() });
    let expert = Expert::new(world.track.clone(), world.pose.clone(), robot);
    let mut guide: Guide<Expert, 320, 1, 5> =
        Guide::new(Config::new(), trees(), Follow::Index(0), expert, robot);
    let r = world.run(&mut guide, &robot, |_| {}, &mut |_, _| {});
    assert!(
        r.completed,
        "{:?}",
        (r.progress_m, r.max_cte_m, &r.stops, &r.line_lost)
    );
    assert!(
        r.mean_cte_m < 0.05,
        "mean cross-track error {}",
        r.mean_cte_m
    );
    let corr = r.speed_curvature_corr.expect("speed and curvature vary");
    assert!(corr < -0.1, "speed-curvature correlation {corr}");
}
