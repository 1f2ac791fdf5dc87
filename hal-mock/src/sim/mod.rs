//! A simulated world behind the same HAL traits as the robot, so the real
//! [`Guide`](trajguide_core::guide::Guide) drives in it unchanged.
//!
//! - [`track`] — closed tracks: oval, figure eight, S-curves, random from a seed;
//! - [`render`] — floor texture (concrete noise, coloured tape, clutter, occluders) and a pinhole camera with D415
//!   colour intrinsics, mounted at a height and tilt, with lighting gain and sensor noise;
//! - here — differential-drive physics with motor lag and limits, the expert demonstrator (pure
//!   pursuit on the ground truth), and the run loop with its metrics.
//!
//! Floors can be concrete, wood or tiles, lit with a gradient and shadows; the tape can have gaps
//! or be left out; the lens can vignette; frames can be RGB or YUYV (as a D415 delivers them)
//! and arrive after a configurable latency. [`survey`] makes varied still scenes with their
//! ground-truth masks.

pub mod render;
pub mod survey;
pub mod track;

use std::cell::Cell;
use std::rc::Rc;

use trajguide_core::control::RobotConfig;
use trajguide_core::control::safety::State;
use trajguide_core::guide::{Guide, Steer, StepReport};
use trajguide_core::hal::{Camera, Captured, Drive, ErrorKind, Instant, WheelSpeeds};
use trajguide_core::preprocess::Grid;
use trajguide_core::{Frame, PixelFormat};

use render::{CameraModel, Floor};
use track::Track;

/// Tape colours by name (RGB).
pub fn tape_colour(name: &str) -> Option<[u8; 3]> {
    Some(match name {
        "yellow" => [215, 225, 45],
        "blue" => [30, 70, 200],
        "red" => [200, 35, 40],
        "green" => [40, 170, 70],
        "black" => [25, 25, 28],
        _ => return None,
    })
}

/// A robot pose: x, y (m) and heading (rad, counter-clockwise from +x).
pub type Pose = (f32, f32, f32);

/// One step of [`World::run_observed`], after its physics.
#[derive(Clone, Copy, Debug)]
pub struct StepView<'a> {
    /// The simulated time of the step.
    pub now: Instant,
    /// The fraction of the time limit used.
    pub progress: f32,
    /// What the guide did.
    pub step: &'a StepReport,
    /// The wheels' actual speeds (after the motor lag).
    pub wheels: WheelSpeeds,
    /// The robot's pose after the step (m, m, rad).
    pub pose: Pose,
    /// The distance to the track's centre line (m).
    pub cte_m: f32,
}

/// Simulation settings.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Camera frames per second.
    pub fps: f32,
    /// Physics and control steps per second.
    pub rate: f32,
    /// Lighting gain (1 = full light, ~0.45 = low light).
    pub light: f32,
    /// Sensor noise amplitude (± levels).
    pub noise: u8,
    /// Tape colour (RGB) and width (m).
    pub tape: [u8; 3],
    /// Tape width (m).
    pub tape_width: f32,
    /// Camera image size.
    pub image: (usize, usize),
    /// Camera height (m) and downward tilt (degrees).
    pub mount: (f32, f32),
    /// Motor time constant (s).
    pub motor_lag: f32,
    /// Give up after this many seconds.
    pub seconds: f32,
    /// Laps to complete.
    pub laps: u32,
    /// Abort when the robot is this far from the line (m).
    pub max_cte: f32,
    /// Noise seed.
    pub seed: u64,
    /// Objects on the floor beside the track.
    pub clutter: usize,
    /// Objects lying across the tape.
    pub occlusion: usize,
    /// Floor material and lighting (gradient, shadows).
    pub look: render::Look,
    /// Deliver YUYV frames (what a D415 sends) instead of RGB.
    pub yuyv: bool,
    /// Time from capture until the frame reaches the guide (s).
    pub latency_s: f32,
    /// Lens vignetting strength, 0..=1 (see [`CameraModel::vignette`]): 0 = none (the
    /// default), 1 = black corners.
    pub vignette: f32,
    /// Fraction of the track's length with the tape removed, 0..=0.9, in gaps 5–20 cm long
    /// placed from `seed` (see [`render::Tape::gaps`]); the ground-truth mask has no tape there.
    /// 0 = unbroken tape (the default).
    pub gaps: f32,
    /// Lay no tape at all: the floor, clutter and occluders stay, the mask is all black (for
    /// "phantom line" frames). Default `false`.
    pub no_tape: bool,
    /// The camera's exposure time (s), 0..=0.1: a frame integrates the view over the last
    /// `exposure_s` of the robot's motion, so motion blur follows speed and turn rate
    /// ([`World::exposure_poses`]). 0 = a sharp frame (the default).
    pub exposure_s: f32,
    /// Exposure drift, 0..=0.6: the light gain swings by ± this fraction over
    /// [`DRIFT_PERIOD_S`], as an auto-exposure hunting or passing clouds do
    /// ([`World::gain_at`]). 0 = constant light (the default).
    pub exposure_drift: f32,
}

/// The longest [`SimConfig::latency_s`] (s).
pub const MAX_LATENCY_S: f32 = 1.0;
/// The longest [`SimConfig::exposure_s`] (s).
pub const MAX_EXPOSURE_S: f32 = 0.1;

/// The period of the [exposure drift](SimConfig::exposure_drift) (s).
pub const DRIFT_PERIOD_S: f32 = 6.0;

/// A run ends early once the guide has kept the robot stopped this long (s): in the still
/// world nothing brings the line back into view, except an
/// [exposure drift](SimConfig::exposure_drift), whose period is shorter. Such a run is not
/// completed either way; ending it saves most of a failed run's time.
pub const STOPPED_END_S: f32 = 10.0;

/// The most sub-frames a motion-blurred frame averages.
pub const MAX_BLUR_SAMPLES: usize = 8;

/// A [`SimConfig`] value out of its range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConfigError {
    /// `vignette` is negative, above 1 or not finite.
    Vignette(f32),
    /// `gaps` is negative, above 0.9 or not finite.
    Gaps(f32),
    /// The camera's height (m) is not in 0.1..=2.
    CameraHeight(f32),
    /// The camera's tilt below the horizon (degrees) is not in 5..=85.
    CameraTilt(f32),
    /// `latency_s` is negative, above 1 s or not finite.
    Latency(f32),
    /// `exposure_s` is negative, above 0.1 s or not finite.
    Exposure(f32),
    /// `exposure_drift` is negative, above 0.6 or not finite.
    ExposureDrift(f32),
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigError::Vignette(v) => write!(f, "vignette strength {v} is not in 0..=1"),
            ConfigError::Gaps(v) => write!(f, "tape gap fraction {v} is not in 0..=0.9"),
            ConfigError::CameraHeight(v) => write!(f, "camera height {v} m is not in 0.1..=2"),
            ConfigError::CameraTilt(v) => write!(f, "camera tilt {v} degrees is not in 5..=85"),
            ConfigError::Latency(v) => write!(f, "latency {v} s is not in 0..=1"),
            ConfigError::Exposure(v) => write!(f, "exposure time {v} s is not in 0..=0.1"),
            ConfigError::ExposureDrift(v) => write!(f, "exposure drift {v} is not in 0..=0.6"),
        }
    }
}

impl std::error::Error for ConfigError {}

impl SimConfig {
    /// Checks the values that have a range: `vignette` in 0..=1, `gaps` in 0..=0.9, the
    /// camera's height in 0.1..=2 m and tilt in 5..=85 degrees, latency in 0..=1 s, exposure
    /// time in 0..=0.1 s and exposure drift in 0..=0.6.
    pub fn check(&self) -> Result<(), ConfigError> {
        if !(0.1..=2.0).contains(&self.mount.0) {
            return Err(ConfigError::CameraHeight(self.mount.0));
        }
        if !(5.0..=85.0).contains(&self.mount.1) {
            return Err(ConfigError::CameraTilt(self.mount.1));
        }
        if !(0.0..=MAX_LATENCY_S).contains(&self.latency_s) {
            return Err(ConfigError::Latency(self.latency_s));
        }
        if !(0.0..=1.0).contains(&self.vignette) {
            return Err(ConfigError::Vignette(self.vignette));
        }
        if !(0.0..=0.9).contains(&self.gaps) {
            return Err(ConfigError::Gaps(self.gaps));
        }
        if !(0.0..=MAX_EXPOSURE_S).contains(&self.exposure_s) {
            return Err(ConfigError::Exposure(self.exposure_s));
        }
        if !(0.0..=0.6).contains(&self.exposure_drift) {
            return Err(ConfigError::ExposureDrift(self.exposure_drift));
        }
        Ok(())
    }
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            fps: 6.0,
            rate: 50.0,
            light: 1.0,
            noise: 6,
            tape: [215, 225, 45],
            tape_width: 0.05,
            image: (640, 480),
            mount: (0.5, 40.0),
            motor_lag: 0.1,
            seconds: 120.0,
            laps: 1,
            max_cte: 0.6,
            seed: 1,
            clutter: 0,
            occlusion: 0,
            look: render::Look::default(),
            yuyv: false,
            latency_s: 0.0,
            vignette: 0.0,
            gaps: 0.0,
            no_tape: false,
            exposure_s: 0.0,
            exposure_drift: 0.0,
        }
    }
}

/// The camera: frames in flight (captured, not yet available because of the latency), oldest
/// first, and the frame last handed to the guide. A poll hands over the newest frame that has
/// become available and drops older ones, as a driver that keeps only the latest frame does;
/// so a latency longer than the frame period delays frames without losing all of them.
pub struct SimCamera {
    /// The frame last handed over.
    buffer: Vec<u8>,
    size: (usize, usize),
    /// Frames in flight: pixels, capture time, when available.
    in_flight: std::collections::VecDeque<(Vec<u8>, Instant, Instant)>,
    /// Buffers to reuse.
    spare: Vec<Vec<u8>>,
    format: PixelFormat,
}

impl SimCamera {
    /// A buffer for the next capture.
    fn take_buffer(&mut self) -> Vec<u8> {
        self.spare
            .pop()
            .unwrap_or_else(|| vec![0; self.buffer.len()])
    }

    /// Queues a captured frame, available at `ready`.
    fn capture(&mut self, pixels: Vec<u8>, at: Instant, ready: Instant) {
        self.in_flight.push_back((pixels, at, ready));
    }
}

impl Camera for SimCamera {
    type Error = ErrorKind;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, ErrorKind> {
        let ready = self.in_flight.iter().take_while(|f| f.2 <= now).count();
        if ready == 0 {
            return Err(nb::Error::WouldBlock);
        }
        for _ in 1..ready {
            let (old, _, _) = self.in_flight.pop_front().expect("counted");
            self.spare.push(old);
        }
        let (pixels, at, _) = self.in_flight.pop_front().expect("counted");
        let old = std::mem::replace(&mut self.buffer, pixels);
        self.spare.push(old);
        let frame = Frame::new(&self.buffer, self.size.0, self.size.1, self.format)
            .map_err(|_| nb::Error::Other(ErrorKind::Protocol))?;
        Ok(Captured {
            frame,
            timestamp: at,
        })
    }
}

/// The drive: remembers the commanded wheel speeds for the physics.
#[derive(Default)]
pub struct SimDrive {
    command: WheelSpeeds,
}

impl Drive for SimDrive {
    type Error = ErrorKind;

    fn set_wheels(&mut self, speeds: WheelSpeeds, _now: Instant) -> Result<(), ErrorKind> {
        self.command = speeds;
        Ok(())
    }

    fn stop(&mut self, _now: Instant) -> Result<(), ErrorKind> {
        self.command = WheelSpeeds::ZERO;
        Ok(())
    }
}

/// The expert demonstrator: pure pursuit on the true track, slowing in curves.
///
/// Its speed comes from the sharpest curve within [`Expert::curve_ahead_m`] of the track ahead
/// ([`Steer::speed_factor`]): at most `sqrt(lateral_accel / curvature)`, so it brakes before a
/// hairpin instead of in it. Its direction (the label `dataset synth` records) does not depend
/// on that speed.
pub struct Expert {
    track: Rc<Track>,
    /// The track's curvature at each point (1/m).
    curvature: Vec<f32>,
    /// The largest sideways acceleration it drives a curve with (m/s²).
    pub lateral_accel: f32,
    /// How far along the track ahead it looks for the sharpest curve (m).
    pub curve_ahead_m: f32,
    /// The speed factor of the last direction given.
    factor: Cell<f32>,
    pose: Rc<Cell<Pose>>,
    /// Look-ahead distance (m).
    pub lookahead: f32,
    /// The track point matched last: the next match searches near it, so the crossing of a
    /// figure eight does not switch branches.
    last: Cell<Option<usize>>,
    robot: RobotConfig,
    /// Human-like reaction delay (s): the command answers the view this long ago.
    pub reaction_s: f32,
    /// Human-like noise: uniform ± this much added to the angular command (before
    /// renormalising).
    pub noise: f32,
    history: std::collections::VecDeque<(Instant, (f32, f32), f32)>,
    rng: u64,
}

impl Expert {
    /// An expert that sees `pose` (shared with the world) on `track`.
    pub fn new(track: Rc<Track>, pose: Rc<Cell<Pose>>, robot: RobotConfig) -> Expert {
        Expert {
            curvature: track.curvatures(),
            track,
            // The guide's own limit for every turn (`RobotConfig::lateral_accel`), so the
            // expert brakes for the curve ahead to the figure the law holds it to.
            lateral_accel: trajguide_core::control::LATERAL_ACCEL,
            curve_ahead_m: 1.0,
            factor: Cell::new(1.0),
            pose,
            lookahead: 0.5,
            last: Cell::new(None),
            robot,
            reaction_s: 0.0,
            noise: 0.0,
            history: std::collections::VecDeque::new(),
            rng: 0x2545_F491_4F6C_DD1D,
        }
    }

    /// The direction on the unit circle for the current pose.
    pub fn direction(&self) -> (f32, f32) {
        self.drive().0
    }

    /// The direction, and the fraction of `v_max` to drive at for the curves ahead.
    fn drive(&self) -> ((f32, f32), f32) {
        let (x, y, th) = self.pose.get();
        let i = self.matched((x, y));
        let n = self.curvature.len();
        let ahead = (self.track.index_ahead(i, self.curve_ahead_m) + n - i % n) % n;
        let sharpest = (0..=ahead)
            .map(|k| self.curvature[(i + k) % n])
            .fold(0.0f32, f32::max);
        let allowed = (self.lateral_accel / sharpest.max(1e-6)).sqrt();
        let factor = (allowed / self.robot.v_max).min(1.0);
        (self.steering_at(i, (x, y, th)), factor)
    }

    fn steering_at(&self, i: usize, (x, y, th): (f32, f32, f32)) -> (f32, f32) {
        let (tx, ty) = self.track.ahead(i, self.lookahead);
        let (dx, dy) = (tx - x, ty - y);
        let (s, c) = th.sin_cos();
        let (fx, ly) = (dx * c + dy * s, -dx * s + dy * c);
        let kappa = 2.0 * ly / (fx * fx + ly * ly).max(1e-6);
        let mut v = self.robot.v_max * (1.0 - 0.5 * (kappa.abs() * 0.5).min(1.0));
        // A curve sharper than `w_max` allows at that speed is driven slower, on the same
        // curvature: clamping the turn instead would cut it and leave the line.
        if v * kappa.abs() > self.robot.w_max {
            v = self.robot.w_max / kappa.abs();
        }
        let w = (v * kappa).clamp(-self.robot.w_max, self.robot.w_max);
        let (l, a) = (v / self.robot.v_max, w / self.robot.w_max);
        let n = (l * l + a * a).sqrt().max(1e-6);
        (l / n, a / n)
    }

    /// The track point nearest `p`: near the last match when the robot is still close to
    /// the track there (within 0.3 m of the global nearest), else the global nearest.
    fn matched(&self, p: (f32, f32)) -> usize {
        let (global, d) = self.track.nearest(p);
        let i = match self.last.get() {
            Some(hint) => {
                let (local, dl) = self.track.nearest_near(p, hint, 60);
                if dl <= d + 0.3 { local } else { global }
            }
            None => global,
        };
        self.last.set(Some(i));
        i
    }
}

impl Steer for Expert {
    fn steer(&mut self, _grid: &Grid, now: Instant) -> Option<(f32, f32)> {
        let (direction, factor) = self.drive();
        self.history.push_back((now, direction, factor));
        // The newest command that is at least `reaction_s` old (the oldest one at first).
        while self.history.len() > 1 && now.seconds_since(self.history[1].0) >= self.reaction_s {
            self.history.pop_front();
        }
        let (_, (l, mut a), factor) = self.history[0];
        self.factor.set(factor);
        if self.noise > 0.0 {
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            let u = (self.rng >> 11) as f32 / (1u64 << 53) as f32;
            a += (2.0 * u - 1.0) * self.noise;
        }
        let n = (l * l + a * a).sqrt().max(1e-6);
        Some((l / n, a / n))
    }

    /// The expert sets its speed from the track ahead itself.
    fn speed_factor(&self, _grid: &Grid, _robot: &RobotConfig) -> f32 {
        self.factor.get()
    }
}

/// What a run measured.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// All laps asked for were completed.
    pub completed: bool,
    /// Laps completed.
    pub laps: u32,
    /// Distance progressed along the track (m).
    pub progress_m: f32,
    /// Mean distance from the line (m).
    pub mean_cte_m: f32,
    /// Largest distance from the line (m).
    pub max_cte_m: f32,
    /// Mean speed over the run (m/s).
    pub mean_speed_mps: f32,
    /// Times the guide entered `LineLost`.
    pub line_lost_events: u32,
    /// Each of those times, with why the line counted as lost (e.g. "grid implausible as a
    /// line: 41 % set").
    pub line_lost: Vec<String>,
    /// Every stop, with its reason.
    pub stops: Vec<String>,
    /// Camera frames rendered.
    pub frames: u32,
    /// Simulated seconds.
    pub seconds: f32,
    /// The driven path (x, y, cross-track error), one point per step.
    pub path: Vec<(f32, f32, f32)>,
    /// Pearson correlation, over the steps while moving, between the robot's speed and the
    /// track's curvature 0.5 m ahead: negative when it slows before curves, as the paper
    /// claims the network does. `None` when speed or curvature did not vary.
    pub speed_curvature_corr: Option<f32>,
}

/// A world: track, floor, camera, robot.
pub struct World {
    /// The track.
    pub track: Rc<Track>,
    floor: Floor,
    camera_model: CameraModel,
    /// The settings.
    pub config: SimConfig,
    /// The robot's pose, shared with an expert if there is one.
    pub pose: Rc<Cell<Pose>>,
    wheels: WheelSpeeds,
}

impl World {
    /// A world around `track`.
    pub fn new(track: Track, config: SimConfig) -> World {
        let floor = Floor::with_look(
            &track,
            config.tape_width,
            config.tape,
            config.seed,
            config.clutter,
            config.occlusion,
            &config.look,
            render::Tape {
                gaps: config.gaps,
                laid: !config.no_tape,
            },
        );
        let mut camera_model = CameraModel::d415(
            config.image.0,
            config.image.1,
            config.mount.0,
            config.mount.1,
        );
        camera_model.vignette = config.vignette;
        let pose = Rc::new(Cell::new(track.start()));
        World {
            track: Rc::new(track),
            floor,
            camera_model,
            config,
            pose,
            wheels: WheelSpeeds::ZERO,
        }
    }

    /// The floor (texture, ground-truth tape and gaps).
    pub fn floor(&self) -> &Floor {
        &self.floor
    }

    /// Renders the camera's view from the current pose into `out` (RGB).
    pub fn render(&self, out: &mut [u8], seed: u64) {
        self.camera_model.render(
            &self.floor,
            self.pose.get(),
            self.config.light,
            self.config.noise,
            seed,
            out,
        );
    }

    /// The light gain at `t` seconds into a run: `light`, swung by the
    /// [exposure drift](SimConfig::exposure_drift) on a sine of period [`DRIFT_PERIOD_S`]
    /// whose phase comes from the seed.
    pub fn gain_at(&self, t: f32) -> f32 {
        let a = self.config.exposure_drift;
        if a == 0.0 {
            return self.config.light;
        }
        let phase = (self.config.seed % 628) as f32 / 100.0;
        let swing = (std::f32::consts::TAU * t / DRIFT_PERIOD_S + phase).sin();
        self.config.light * (1.0 + a * swing)
    }

    /// The camera's poses during one exposure that ends now, for a robot moving at `v` m/s
    /// and turning at `w` rad/s: the current pose and, with an
    /// [exposure time](SimConfig::exposure_s), earlier ones along the motion, one per 5 mm of
    /// travel of the camera's view (a point 1 m away for the turn), at most
    /// [`MAX_BLUR_SAMPLES`].
    pub fn exposure_poses(&self, v: f32, w: f32) -> Vec<(f32, f32, f32)> {
        let now = self.pose.get();
        let t = self.config.exposure_s;
        let sweep = (v.abs() + w.abs()) * t;
        let n = ((sweep / 0.005).ceil() as usize).clamp(1, MAX_BLUR_SAMPLES);
        (0..n)
            .map(|k| {
                // Back along a constant-velocity arc, `tau` seconds before now.
                let tau = if n == 1 {
                    0.0
                } else {
                    t * k as f32 / (n - 1) as f32
                };
                let (x, y, th) = now;
                let mid = th - w * tau / 2.0;
                (
                    x - v * mid.cos() * tau,
                    y - v * mid.sin() * tau,
                    th - w * tau,
                )
            })
            .collect()
    }

    /// Renders what the camera records at `t` seconds into a run while moving at `v` m/s and
    /// turning at `w` rad/s: the [gain](World::gain_at) of that moment and the
    /// [motion blur](World::exposure_poses) of that motion. Without exposure time or drift it
    /// is exactly [`render`](World::render).
    pub fn render_moving(&self, out: &mut [u8], seed: u64, t: f32, (v, w): (f32, f32)) {
        self.camera_model.render_exposure(
            &self.floor,
            &self.exposure_poses(v, w),
            self.gain_at(t),
            self.config.noise,
            seed,
            out,
        );
    }

    /// The ground-truth mask (255 = tape) of the camera's view from the current pose.
    pub fn render_mask(&self, out: &mut [u8]) {
        self.camera_model
            .render_mask(&self.floor, self.pose.get(), out);
    }

    /// The robot's forward speed (m/s) and turn rate (rad/s) from its wheels' speeds.
    fn motion(&self, robot: &RobotConfig) -> (f32, f32) {
        let to_mps = std::f32::consts::PI * robot.wheel_diameter / 60.0;
        let (vl, vr) = (
            self.wheels.left_rpm * to_mps,
            self.wheels.right_rpm * to_mps,
        );
        ((vl + vr) / 2.0, (vr - vl) / robot.track_width)
    }

    fn physics(&mut self, command: WheelSpeeds, dt: f32, robot: &RobotConfig) {
        let k = (dt / self.config.motor_lag.max(1e-3)).min(1.0);
        let lag = |w: f32, c: f32| w + (c.clamp(-robot.max_rpm, robot.max_rpm) - w) * k;
        self.wheels = WheelSpeeds {
            left_rpm: lag(self.wheels.left_rpm, command.left_rpm),
            right_rpm: lag(self.wheels.right_rpm, command.right_rpm),
        };
        let (v, w) = self.motion(robot);
        let (x, y, th) = self.pose.get();
        let th2 = th + w * dt;
        let mid = th + w * dt / 2.0;
        self.pose
            .set((x + v * mid.cos() * dt, y + v * mid.sin() * dt, th2));
    }

    /// Drives `guide` until the laps are done, the time is up, or the robot leaves the line.
    /// `on_step` gets the fraction of the time limit used; `on_frame` every rendered frame
    /// (number, RGB bytes).
    pub fn run<S: Steer, const W: usize, const C: usize, const K: usize>(
        &mut self,
        guide: &mut Guide<S, W, C, K>,
        robot: &RobotConfig,
        mut on_step: impl FnMut(f32),
        on_frame: &mut dyn FnMut(u32, &[u8]),
    ) -> Report {
        self.run_observed(
            guide,
            robot,
            &mut |v| {
                on_step(v.progress);
                true
            },
            on_frame,
        )
    }

    /// [`World::run`] with the whole of every step shown to `observe` (after the physics of
    /// the step): what a live view or a pacing loop needs. Observing changes nothing in the
    /// run, except that `observe` returning `false` ends it there (a stop button), with a
    /// stop `stopped by the observer` in the report.
    pub fn run_observed<S: Steer, const W: usize, const C: usize, const K: usize>(
        &mut self,
        guide: &mut Guide<S, W, C, K>,
        robot: &RobotConfig,
        observe: &mut dyn FnMut(&StepView<'_>) -> bool,
        on_frame: &mut dyn FnMut(u32, &[u8]),
    ) -> Report {
        let (w, h) = self.config.image;
        let format = if self.config.yuyv {
            PixelFormat::Yuyv422
        } else {
            PixelFormat::Rgb888
        };
        let mut camera = SimCamera {
            buffer: vec![0; w * h * format.bytes_per_pixel()],
            size: (w, h),
            in_flight: std::collections::VecDeque::new(),
            spare: Vec::new(),
            format,
        };
        let mut rgb = vec![0u8; w * h * 3];
        let mut drive = SimDrive::default();
        let mut estop = crate::MockPin::default();
        let dt = 1.0 / self.config.rate;
        let frame_every = (self.config.rate / self.config.fps).max(1.0).round() as u64;
        let mut report = Report::default();
        let (i0, _) = self.track.nearest((self.pose.get().0, self.pose.get().1));
        let mut last_arc = self.track.arc(i0);
        let mut last_index = i0;
        let (mut cte_sum, mut speed_sum) = (0.0f64, 0.0f64);
        // Sums for the speed-curvature correlation: n, x, y, xx, yy, xy.
        let mut corr = [0.0f64; 6];
        let curvature = self.track.curvatures();
        let steps = (self.config.seconds * self.config.rate) as u64;
        let mut step = 0;
        let mut stopped_since: Option<Instant> = None;
        while step < steps {
            let now = Instant((step as f64 * dt as f64 * 1e6) as u64);
            if step % frame_every == 0 {
                let t = now.seconds_since(Instant(0));
                self.render_moving(&mut rgb, self.config.seed ^ step, t, self.motion(robot));
                on_frame(report.frames, &rgb);
                let mut pixels = camera.take_buffer();
                if self.config.yuyv {
                    rgb_to_yuyv(&rgb, &mut pixels);
                } else {
                    pixels.copy_from_slice(&rgb);
                }
                let ready = Instant(now.0 + (self.config.latency_s.max(0.0) * 1e6) as u64);
                camera.capture(pixels, now, ready);
                report.frames += 1;
            }
            let r = guide.step(now, &mut camera, &mut drive, &mut estop);
            if let Some(t) = r.transition {
                stopped_since = matches!(t.to, State::Stopped(_)).then_some(now);
                match t.to {
                    State::LineLost { .. } => {
                        report.line_lost_events += 1;
                        report.line_lost.push(format!(
                            "{:.1} s: {}",
                            now.seconds_since(Instant(0)),
                            r.sight.map_or("no frame".into(), |s| s.to_string())
                        ));
                    }
                    State::Stopped(reason) if step > 0 => report.stops.push(format!(
                        "{:.1} s: {}",
                        now.seconds_since(Instant(0)),
                        reason
                    )),
                    _ => {}
                }
            }
            self.physics(drive.command, dt, robot);
            let (x, y, _) = self.pose.get();
            let (i, cte) = self.track.nearest_near((x, y), last_index, 150);
            last_index = i;
            let arc = self.track.arc(i);
            let len = self.track.length();
            let mut d = arc - last_arc;
            if d > len / 2.0 {
                d -= len;
            } else if d < -len / 2.0 {
                d += len;
            }
            last_arc = arc;
            report.progress_m += d;
            cte_sum += cte as f64;
            let speed = self.motion(robot).0;
            speed_sum += speed as f64;
            if speed > 0.05 {
                let k = curvature[self.track.index_ahead(i, 0.5)] as f64;
                let v = speed as f64;
                for (s, x) in corr.iter_mut().zip([1.0, v, k, v * v, k * k, v * k]) {
                    *s += x;
                }
            }
            report.max_cte_m = report.max_cte_m.max(cte);
            report.path.push((x, y, cte));
            step += 1;
            let go_on = observe(&StepView {
                now,
                progress: step as f32 / steps as f32,
                step: &r,
                wheels: self.wheels,
                pose: (x, y, self.pose.get().2),
                cte_m: cte,
            });
            if !go_on {
                report.stops.push(format!(
                    "{:.1} s: stopped by the observer",
                    now.seconds_since(Instant(0))
                ));
                report.laps = (report.progress_m / len).max(0.0) as u32;
                break;
            }
            report.laps = (report.progress_m / len).max(0.0) as u32;
            let stopped_long = stopped_since.is_some_and(|t| now.seconds_since(t) > STOPPED_END_S);
            if report.laps >= self.config.laps || cte > self.config.max_cte || stopped_long {
                break;
            }
        }
        report.seconds = step as f32 * dt;
        report.completed = report.laps >= self.config.laps;
        report.mean_cte_m = (cte_sum / step.max(1) as f64) as f32;
        report.mean_speed_mps = (speed_sum / step.max(1) as f64) as f32;
        let [n, sx, sy, sxx, syy, sxy] = corr;
        let (vx, vy) = (n * sxx - sx * sx, n * syy - sy * sy);
        report.speed_curvature_corr = (n > 10.0 && vx > 1e-9 && vy > 1e-9)
            .then(|| ((n * sxy - sx * sy) / (vx * vy).sqrt()) as f32);
        if !report.completed && report.max_cte_m > self.config.max_cte {
            report.stops.push(format!(
                "{:.1} s: left the line (cross-track error over {} m)",
                report.seconds, self.config.max_cte
            ));
        }
        if !report.completed && step >= steps {
            // The time ran out before the laps did: too slow, or going round the wrong way.
            report.stops.push(format!(
                "{:.1} s: out of time with {:.1} of {:.1} m driven",
                report.seconds,
                report.progress_m.max(0.0),
                self.track.length() * self.config.laps as f32
            ));
        }
        report
    }
}

/// Uniform numbers in `0..1` from `seed` (xorshift), the stream the dataset generators draw
/// their conditions from.
pub fn uniform(seed: u64) -> impl FnMut() -> f32 {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    }
}

/// RGB to YUYV 4:2:2 with BT.601 limited range (what a UVC camera sends); each pair of pixels
/// shares the mean of their chroma.
pub fn rgb_to_yuyv(rgb: &[u8], out: &mut [u8]) {
    for (px, m) in rgb.chunks_exact(6).zip(out.chunks_exact_mut(4)) {
        let f = |i: usize| (px[i] as f32, px[i + 1] as f32, px[i + 2] as f32);
        let (a, b) = (f(0), f(3));
        let y = |(r, g, b): (f32, f32, f32)| 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
        let u = |(r, g, b): (f32, f32, f32)| 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
        let v = |(r, g, b): (f32, f32, f32)| 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
        let q = |x: f32| x.round().clamp(0.0, 255.0) as u8;
        m[0] = q(y(a));
        m[1] = q((u(a) + u(b)) / 2.0);
        m[2] = q(y(b));
        m[3] = q((v(a) + v(b)) / 2.0);
    }
}
