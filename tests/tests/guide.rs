//! The real `Guide::step` against scripted devices and a fake clock: following, steering
//! towards the line, and stopping for a stale camera, an e-stop, a drive error and a lost line.

use trajguide_core::control::baseline::Baseline;
use trajguide_core::control::safety::{Action, Reason, State};
use trajguide_core::control::{Edge, RobotConfig, Sight};
use trajguide_core::guide::Guide;
use trajguide_core::hal::{ErrorKind, Instant};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, PixelFormat, TreeSet};
use trajguide_hal_mock::{DriveCall, FakeClock, MockPin, RecordingDrive, ScriptedCamera, Shot};
use trajguide_tests::fixtures;

const W: usize = 64;
const H: usize = 48;

/// A grey floor with a saturated yellow stripe starting at column `x` (none if `x >= W`).
fn frame(x: usize, at: Instant) -> Shot {
    stripe(at, |_| x)
}

/// A frame with an 8-pixel stripe starting at column `start(row)` on every row.
fn stripe(at: Instant, start: impl Fn(usize) -> usize) -> Shot {
    let mut data = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        let x = start(y);
        for c in 0..W {
            let on = (x..x + 8).contains(&c);
            data.extend_from_slice(if on { &[220, 230, 40] } else { &[90, 90, 90] });
        }
    }
    Shot::Frame {
        data,
        width: W,
        height: H,
        format: PixelFormat::Rgb888,
        at,
    }
}

type TestGuide = Guide<Baseline, W, 1, 5>;

fn guide() -> TestGuide {
    let tree = std::fs::read(fixtures().join("trees/rr_line.json")).unwrap();
    let trees = TreeSet::from_json(&tree).unwrap();
    Guide::new(
        Config::new(),
        trees,
        Follow::Index(0),
        Baseline::default(),
        RobotConfig::default(),
    )
}

struct Rig {
    guide: TestGuide,
    camera: ScriptedCamera,
    drive: RecordingDrive,
    estop: MockPin,
    clock: FakeClock,
}

impl Rig {
    fn new() -> Rig {
        Rig {
            guide: guide(),
            camera: ScriptedCamera::default(),
            drive: RecordingDrive::default(),
            estop: MockPin::default(),
            clock: FakeClock::default(),
        }
    }

    /// Advances 100 ms, queues `shot` (a frame captured now, if `Some(x)`) and steps.
    fn step(&mut self, stripe: Option<usize>) -> trajguide_core::guide::StepReport {
        let now = self.clock.advance_ms(100);
        self.camera.push(match stripe {
            Some(x) => frame(x, now),
            None => Shot::Nothing,
        });
        self.guide
            .step(now, &mut self.camera, &mut self.drive, &mut self.estop)
    }
}

#[test]
fn follows_a_centred_line_and_ramps_up() {
    let mut r = Rig::new();
    let first = r.step(Some(28));
    assert_eq!(first.state, State::Following);
    let mut last = first.command;
    for _ in 0..20 {
        let s = r.step(Some(28));
        assert_eq!(s.action, Action::Follow);
        assert!(
            s.command.left_rpm >= last.left_rpm - 1e-3,
            "acceleration must be gradual"
        );
        assert!(
            s.command.left_rpm - last.left_rpm <= 12.0 + 1e-3,
            "at most 120 RPM/s"
        );
        last = s.command;
    }
    assert!(
        last.left_rpm > 10.0 && (last.left_rpm - last.right_rpm).abs() < 0.2 * last.left_rpm,
        "{last:?}"
    );
}

#[test]
fn steers_towards_the_line() {
    for (x, right_turn) in [(50, true), (6, false)] {
        let mut r = Rig::new();
        let mut s = r.step(Some(x));
        for _ in 0..15 {
            s = r.step(Some(x));
        }
        let (l, rr) = (s.command.left_rpm, s.command.right_rpm);
        assert_eq!(l > rr, right_turn, "stripe at {x}: {l} vs {rr}");
    }
}

#[test]
fn stale_camera_stops_within_the_limit() {
    let mut r = Rig::new();
    for _ in 0..5 {
        r.step(Some(28));
    }
    // stale_s = 0.6: the 7th silent 100 ms step is past the limit.
    let mut stopped_at = None;
    for k in 1..=10 {
        let s = r.step(None);
        if s.action == Action::Stop {
            stopped_at = Some(k);
            assert_eq!(s.state, State::Stopped(Reason::StaleFrame));
            assert_eq!(s.transition.unwrap().reason, Reason::StaleFrame);
            break;
        }
        assert_ne!(r.drive.last(), Some(DriveCall::Stop));
    }
    assert_eq!(stopped_at, Some(7));
    assert_eq!(r.drive.last(), Some(DriveCall::Stop));
    // Frames again: resume.
    assert_eq!(r.step(Some(28)).action, Action::Follow);
}

#[test]
fn estop_stops_at_once_until_released() {
    let mut r = Rig::new();
    for _ in 0..5 {
        r.step(Some(28));
    }
    r.estop.high = true;
    let s = r.step(Some(28));
    assert_eq!(
        (s.action, s.state),
        (Action::Stop, State::Stopped(Reason::EStop))
    );
    assert_eq!(r.drive.last(), Some(DriveCall::Stop));
    assert_eq!(r.step(Some(28)).action, Action::Stop);
    r.estop.high = false;
    assert_eq!(r.step(Some(28)).action, Action::Follow);
}

#[test]
fn drive_error_stops_and_latches() {
    let mut r = Rig::new();
    r.drive.fail_on = vec![(3, ErrorKind::Timeout)];
    for _ in 0..3 {
        r.step(Some(28));
    }
    let s = r.step(Some(28));
    assert_eq!(s.state, State::Stopped(Reason::Drive(ErrorKind::Timeout)));
    assert_eq!(s.command.left_rpm, 0.0);
    assert_eq!(
        r.drive.last(),
        Some(DriveCall::Stop),
        "the guide tries to stop the failed drive"
    );
    assert_eq!(
        r.step(Some(28)).action,
        Action::Stop,
        "a drive fault latches"
    );
    r.guide.clear_fault();
    assert_eq!(r.step(Some(28)).action, Action::Follow);
}

#[test]
fn camera_error_stops() {
    let mut r = Rig::new();
    r.step(Some(28));
    let now = r.clock.advance_ms(100);
    r.camera.push(Shot::Fail(ErrorKind::Disconnected));
    let s = r.guide.step(now, &mut r.camera, &mut r.drive, &mut r.estop);
    assert_eq!(
        s.state,
        State::Stopped(Reason::Camera(ErrorKind::Disconnected))
    );
}

#[test]
fn lost_line_holds_then_slows_to_a_stop() {
    let mut r = Rig::new();
    for _ in 0..20 {
        r.step(Some(28));
    }
    let cruising = r.step(Some(28)).command;
    let empty = W; // no stripe
    let s = r.step(Some(empty));
    assert_eq!(
        (s.action, s.transition.unwrap().reason),
        (Action::Hold, Reason::LineLost)
    );
    assert_eq!(s.command, cruising, "holds the last command");
    let mut actions = vec![];
    let mut last = s.command;
    for _ in 0..30 {
        let s = r.step(Some(empty));
        actions.push(s.action);
        if s.action == Action::Decelerate {
            assert!(s.command.left_rpm <= last.left_rpm);
        }
        last = s.command;
    }
    assert!(actions.contains(&Action::Hold) && actions.contains(&Action::Decelerate));
    assert_eq!(r.guide.state(), State::Stopped(Reason::LineLostTimeout));
    assert_eq!(last.left_rpm, 0.0);
    assert_eq!(r.step(Some(28)).action, Action::Follow);
}

/// With a search configured, a robot that loses the line turns in place towards the side it
/// last steered to, for no longer than the search allows (in time and in angle), then slows
/// to a stop; the line coming back resumes following at any point.
#[test]
fn lost_line_search_turns_towards_the_last_side_and_is_bounded() {
    for (stripe, side) in [(4usize, 1.0f32), (52, -1.0)] {
        let mut robot = RobotConfig::default();
        robot.search_s = 2.0;
        robot.search_deg = 60.0;
        robot.search_w = 0.8;
        // 60 degrees at 0.8 rad/s: the angle bounds the search before the time does.
        let search = robot.search_duration_s();
        assert!((search - 60f32.to_radians() / 0.8).abs() < 1e-6);
        let tree = std::fs::read(fixtures().join("trees/rr_line.json")).unwrap();
        let mut r = Rig::new();
        r.guide = Guide::new(
            Config::new(),
            TreeSet::from_json(&tree).unwrap(),
            Follow::Index(0),
            Baseline::default(),
            robot,
        );
        for _ in 0..20 {
            r.step(Some(stripe));
        }
        let mut searching = 0;
        let mut last = None;
        for _ in 0..40 {
            let s = r.step(Some(W));
            if s.action == Action::Search {
                searching += 1;
                // Turning in place towards the side of the line: the wheels run opposite ways.
                let (l, rr) = (s.command.left_rpm, s.command.right_rpm);
                assert!(l * rr <= 0.0, "{l} {rr}");
                assert!((rr - l) * side >= 0.0, "stripe {stripe}: {l} {rr}");
            }
            last = Some(s);
        }
        // 100 ms steps: the search lasts its duration, give or take a step.
        let steps = (search * 10.0).round() as i32;
        assert!(
            (searching - steps).abs() <= 1,
            "{searching} search steps, want {steps}"
        );
        assert_eq!(r.guide.state(), State::Stopped(Reason::LineLostTimeout));
        assert_eq!(last.unwrap().command.left_rpm, 0.0);
        assert_eq!(r.step(Some(stripe)).action, Action::Follow);
    }
    // Off by default: the robot holds, then slows down, and never turns on its own.
    assert_eq!(RobotConfig::default().search_duration_s(), 0.0);
}

/// A line that left the view by a side edge must come back by that edge while the robot holds
/// (`docs/line-rule.md`, "Where the line left"); a stopped robot takes a line anywhere.
#[test]
fn a_line_lost_by_the_left_edge_is_awaited_there_until_the_robot_stops() {
    let mut r = Rig::new();
    for _ in 0..20 {
        r.step(Some(0));
    }
    assert_eq!(r.step(Some(W)).action, Action::Hold);
    // A stripe in the middle while holding is not the line that left.
    let s = r.step(Some(28));
    assert_eq!(s.sight, Some(Sight::AwayFromExit { edge: Edge::Left }));
    assert_eq!(s.action, Action::Hold);
    for _ in 0..30 {
        r.step(Some(W));
    }
    assert_eq!(r.guide.state(), State::Stopped(Reason::LineLostTimeout));
    let s = r.step(Some(28));
    assert_eq!((s.sight, s.action), (Some(Sight::Seen), Action::Follow));
}

/// The first non-zero left-wheel command of `commands`.
fn first_moving(commands: &[f32]) -> f32 {
    commands.iter().copied().find(|&c| c != 0.0).unwrap_or(0.0)
}

#[test]
fn after_a_fault_and_a_long_wait_the_wheels_ramp_up_from_zero() {
    let mut r = Rig::new();
    let start: Vec<f32> = (0..20).map(|_| r.step(Some(28)).command.left_rpm).collect();
    let ramp_step = first_moving(&start);
    assert!(ramp_step > 0.0 && ramp_step <= 12.0 + 1e-3, "{start:?}");
    assert!(start[19] > 30.0, "up to speed: {start:?}");
    // The drive fails (a port that went away); the caller waits 3 s for it, sets the
    // controller up again and clears the fault.
    r.drive.fail_on = vec![(r.drive.calls.len(), ErrorKind::Disconnected)];
    assert_eq!(r.step(Some(28)).command.left_rpm, 0.0);
    r.clock.advance_ms(3000);
    r.guide.clear_fault();
    let again: Vec<f32> = (0..5).map(|_| r.step(Some(28)).command.left_rpm).collect();
    assert!(
        first_moving(&again) <= ramp_step + 1e-3,
        "{again:?} vs {ramp_step}"
    );
    assert_eq!(again[0], 0.0, "{again:?}");
}

#[test]
fn a_step_later_than_the_drive_watchdog_restarts_from_zero() {
    let mut r = Rig::new();
    r.guide = guide().with_drive_watchdog(0.5);
    let start: Vec<f32> = (0..20).map(|_| r.step(Some(28)).command.left_rpm).collect();
    let ramp_step = first_moving(&start);
    assert!(start[19] > 30.0, "up to speed: {start:?}");
    // A step 0.7 s after the last (SIGSTOP): the controller's watchdog stopped the motors meanwhile.
    r.clock.advance_ms(600);
    let again: Vec<f32> = (0..3).map(|_| r.step(Some(28)).command.left_rpm).collect();
    assert_eq!(again[0], 0.0, "{again:?}");
    assert!(
        first_moving(&again) <= ramp_step + 1e-3,
        "{again:?} vs {ramp_step}"
    );
    // A step 0.4 s later, within the watchdog period, is no freeze: the speed carries on up.
    r.clock.advance_ms(300);
    let later = r.step(Some(28)).command.left_rpm;
    assert!(later > again[2], "{later} after {again:?}");
}

/// Steers straight ahead whatever it sees, so only the guide's slowing changes the speed.
struct Straight;

impl trajguide_core::guide::Steer for Straight {
    fn steer(&mut self, _grid: &trajguide_core::Grid, _now: Instant) -> Option<(f32, f32)> {
        Some((1.0, 0.0))
    }
}

/// A stripe up the middle of the lower half that, in the upper half, bends off to the right
/// edge (3 pixels per row) when `bends`.
fn bent(bends: bool, at: Instant) -> Shot {
    stripe(at, |y| {
        if bends && y < H / 2 {
            28 + 3 * (H / 2 - y)
        } else {
            28
        }
    })
}

/// The wheel speed after 3 s of frames of one stripe, at 1 m/s.
fn settled_rpm(bends: bool, robot: RobotConfig) -> f32 {
    let tree = std::fs::read(fixtures().join("trees/rr_line.json")).unwrap();
    let trees = TreeSet::from_json(&tree).unwrap();
    let mut guide: Guide<Straight, W, 1, 5> =
        Guide::new(Config::new(), trees, Follow::Index(0), Straight, robot);
    let (mut camera, mut drive) = (ScriptedCamera::default(), RecordingDrive::default());
    let (mut estop, mut clock) = (MockPin::default(), FakeClock::default());
    let mut report = None;
    for _ in 0..30 {
        let now = clock.advance_ms(100);
        camera.push(bent(bends, now));
        report = Some(guide.step(now, &mut camera, &mut drive, &mut estop));
    }
    let r = report.unwrap();
    assert_eq!(r.state, State::Following, "{r:?}");
    assert!((r.command.left_rpm - r.command.right_rpm).abs() < 1e-3);
    r.command.left_rpm
}

/// Slowing for the curve in view (`core::control::ahead`, `docs/control.md`): with the same
/// straight-ahead direction, a line that leaves the view at the side slows the robot to
/// `ahead_min_v`; a straight line does not; `ahead_gain` 0 turns it off.
#[test]
fn a_line_turning_out_of_view_slows_the_robot_to_the_floor() {
    let mut robot = RobotConfig::default();
    robot.v_max = 1.0;
    robot.max_rpm = 200.0;
    let full = 1.0 * 60.0 / (std::f32::consts::PI * robot.wheel_diameter);
    let straight = settled_rpm(false, robot);
    let bent = settled_rpm(true, robot);
    assert!(
        (straight - full).abs() < 0.01,
        "{straight} rpm, want {full}"
    );
    let floor = full * robot.ahead_min_v;
    assert!((bent - floor).abs() < 0.01, "{bent} rpm, want {floor}");
    robot.ahead_gain = 0.0;
    assert!((settled_rpm(true, robot) - full).abs() < 0.01);
}
