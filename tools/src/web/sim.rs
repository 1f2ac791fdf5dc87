//! The live view of a simulated run: real-time pacing, a snapshot per rendered frame, and the
//! loop's latency with and without a page open.

use std::time::{Duration, Instant};

use trajguide_core::control::RobotConfig;
use trajguide_core::control::safety::State;
use trajguide_core::hal::WheelSpeeds;
use trajguide_hal_mock::sim::StepView;

use trajguide_core::Grid;
use trajguide_core::guide::Steer;

use super::{Input, Picture, Snapshot, Status, Teleop, Viewer};
use crate::robot::teleop::{Command, Key};

/// Stops kept for the page.
const STOPS_SHOWN: usize = 20;

/// Step times (wall clock) of the steps that rendered and processed a frame, in ms, split by
/// whether a page was open.
#[derive(Clone, Debug, Default)]
pub struct Latency {
    /// No page open.
    pub alone: Vec<f32>,
    /// At least one page open.
    pub watched: Vec<f32>,
}

impl Latency {
    /// `p50 X ms, p99 Y ms over N frames` of one group, or `none`.
    pub fn describe(samples: &[f32]) -> String {
        if samples.is_empty() {
            return "no frames".into();
        }
        let mut s = samples.to_vec();
        s.sort_by(f32::total_cmp);
        let q = |p: f32| s[((s.len() - 1) as f32 * p).round() as usize];
        format!(
            "p50 {:.2} ms, p99 {:.2} ms over {} frames",
            q(0.5),
            q(0.99),
            s.len()
        )
    }
}

/// Follows a simulated run for the page.
pub struct LiveSim<'a> {
    viewer: &'a Viewer,
    robot: RobotConfig,
    size: (usize, usize),
    wall0: Instant,
    /// When the previous step ended (after any pacing sleep).
    step_start: Instant,
    stops: Vec<String>,
    last_frame_s: Option<f32>,
    fps: f32,
    /// The last direction steered, and when it was first steered.
    direction: (Option<(f32, f32)>, u64),
    /// The step times measured.
    pub latency: Latency,
}

/// Linear and angular speed of wheel speeds.
pub fn twist(w: WheelSpeeds, robot: &RobotConfig) -> (f32, f32) {
    let to_mps = std::f32::consts::PI * robot.wheel_diameter / 60.0;
    let (l, r) = (w.left_rpm * to_mps, w.right_rpm * to_mps);
    ((l + r) / 2.0, (r - l) / robot.track_width)
}

/// The safety state in words.
pub fn state_text(s: State) -> String {
    match s {
        State::Following => "following".into(),
        State::LineLost { .. } => "line lost".into(),
        State::Stopped(r) => format!("stopped: {r}"),
    }
}

impl<'a> LiveSim<'a> {
    /// A run of `size` (w, h) camera frames shown on `viewer`.
    pub fn new(viewer: &'a Viewer, robot: RobotConfig, size: (usize, usize)) -> LiveSim<'a> {
        let now = Instant::now();
        LiveSim {
            viewer,
            robot,
            size,
            wall0: now,
            step_start: now,
            stops: Vec::new(),
            last_frame_s: None,
            fps: 0.0,
            direction: (None, 0),
            latency: Latency::default(),
        }
    }

    /// After each step: `rendered` whether the step rendered a frame, `frame` the frame when
    /// it was copied for the page ([`Viewer::wants_frame`]).
    /// `false` when a page pressed stop in a run that takes no teleop (the run ends there;
    /// with teleop, [`WebSteer`] takes the stop).
    pub fn step(&mut self, v: &StepView<'_>, rendered: bool, frame: Option<Vec<u8>>) -> bool {
        let teleop = self.viewer.teleop();
        if !teleop.enabled() && teleop.poll().contains(&Input::Key(Key::Stop)) {
            return false;
        }
        let t = v.now.seconds_since(trajguide_core::hal::Instant(0));
        let took_ms = self.step_start.elapsed().as_secs_f32() * 1e3;
        if let Some(tr) = v.step.transition
            && let State::Stopped(reason) = tr.to
        {
            self.stops.push(format!("{t:.1} s: {reason}"));
            if self.stops.len() > STOPS_SHOWN {
                self.stops.remove(0);
            }
        }
        if v.step.direction.is_some() && v.step.direction != self.direction.0 {
            self.direction = (v.step.direction, super::snapshot::wall_ms());
        }
        if rendered {
            if self.viewer.viewers() > 0 {
                self.latency.watched.push(took_ms);
            } else {
                self.latency.alone.push(took_ms);
            }
        }
        if let Some(data) = frame {
            if let Some(t0) = self.last_frame_s.replace(t)
                && t > t0
            {
                let f = 1.0 / (t - t0);
                self.fps = if self.fps == 0.0 {
                    f
                } else {
                    0.8 * self.fps + 0.2 * f
                };
            }
            let (lin, ang) = twist(v.step.command, &self.robot);
            self.viewer.publish(Snapshot {
                picture: Some(Picture {
                    data,
                    width: self.size.0,
                    height: self.size.1,
                    format: trajguide_core::PixelFormat::Rgb888,
                }),
                status: Status {
                    mode: "sim",
                    t_s: t,
                    wall_ms: super::snapshot::wall_ms(),
                    command_ms: self.direction.1,
                    state: state_text(v.step.state),
                    stops: self.stops.clone(),
                    v: lin,
                    w: ang,
                    rpm: [v.step.command.left_rpm, v.step.command.right_rpm],
                    measured_rpm: Some([v.wheels.left_rpm, v.wheels.right_rpm]),
                    fps: self.fps,
                    latency_ms: took_ms,
                    cte_m: Some(v.cte_m),
                    direction: v.step.direction.map(|(l, a)| [l, a]),
                    teleop: self.viewer.teleop().enabled(),
                    ..Status::default()
                },
            });
        }
        // Real time: the step after this one starts when its simulated time has come.
        let due = self.wall0 + Duration::from_secs_f32(t.max(0.0));
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        self.step_start = Instant::now();
        true
    }
}

/// Steering from the page, for `sim --controller teleop`: the page's keys latch a command as
/// the terminal teleop's do, its joystick or gamepad sets it, and the deadman zeroes it. The
/// direction goes through the guide like any other, so the line rule and the safety states
/// still apply (a robot steered off the line stops).
pub struct WebSteer<'a> {
    teleop: &'a Teleop,
    command: Command,
}

impl<'a> WebSteer<'a> {
    /// Steering from `teleop`, standing still until the page says otherwise.
    pub fn new(teleop: &'a Teleop) -> WebSteer<'a> {
        WebSteer {
            teleop,
            command: Command::default(),
        }
    }
}

impl Steer for WebSteer<'_> {
    fn steer(&mut self, _grid: &Grid, _now: trajguide_core::hal::Instant) -> Option<(f32, f32)> {
        for input in self.teleop.poll() {
            match input {
                Input::Key(k) => self.command.apply(k),
                Input::Set(c) => self.command = c,
                Input::Record(_) => {}
            }
        }
        Some((self.command.linear, self.command.angular))
    }

    /// A person steering sets the speed.
    fn speed_factor(&self, _grid: &Grid, _robot: &RobotConfig) -> f32 {
        1.0
    }
}
