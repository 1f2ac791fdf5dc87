//! The whole loop in one type: [`Guide::step`] takes `now` and the devices, and turns the newest
//! camera frame into a wheel command — preprocessing, colour choice, steering (network or
//! baseline), control law and safety. The firmware, the simulator and the Linux robot all call
//! this same `step`.

use embedded_hal::digital::InputPin;

use crate::control::baseline::Baseline;
use crate::control::law::{Shaper, wheel_targets, wheel_targets_at};
use crate::control::safety::{Action, Inputs, Reason, Safety, State, Transition};
use crate::control::{LineTracker, RobotConfig, Sight};
use crate::hal::{Camera, Drive, Error as _, Instant, WheelSpeeds};
use crate::preprocess::{Config, Grid, PreprocessError, Preprocessor};
use crate::tree::{ColorSelector, Follow, TreeSet};

/// Something that turns a grid into a direction `(linear, angular)` on the unit circle.
pub trait Steer {
    /// The direction, or `None` when the line is not visible.
    fn steer(&mut self, grid: &Grid, now: Instant) -> Option<(f32, f32)>;

    /// The speeds `(v_max, w_max)` the direction is given at, when they are fixed rather than
    /// the robot's: the guide then keeps the curvature the direction means there and scales
    /// the speed to the robot's `v_max` ([`wheel_targets_at`]). `None`: the direction is for
    /// this robot's own `v_max` and `w_max`.
    fn reference(&self) -> Option<(f32, f32)> {
        None
    }

    /// The fraction (0..=1) of the commanded speed to drive at for the curve ahead, asked
    /// after each [`Steer::steer`] that gave a direction: by default the guide's own rule for
    /// the curve in view ([`RobotConfig::ahead_factor`]). A driver that sets its own speed
    /// gives its own: the simulator's expert from the track ahead, a person (teleop) 1.
    fn speed_factor(&self, grid: &Grid, robot: &RobotConfig) -> f32 {
        robot.ahead_factor(grid)
    }
}

/// The speeds the demonstrations are labelled at (`dataset synth` and `dataset dagger` label
/// every frame with the ideal expert of the default robot): a network's direction means the
/// curvature it has at these speeds.
pub const LABEL_SPEEDS: (f32, f32) = (0.5, 1.5);

impl Steer for Baseline {
    fn steer(&mut self, grid: &Grid, now: Instant) -> Option<(f32, f32)> {
        Baseline::steer(self, grid, now)
    }
}

pub use crate::nn::Network;

/// A network's two outputs as a direction on the unit circle (it is trained on unit-length
/// targets), or `None` when they have no direction (zero, or not finite).
pub fn unit_direction([l, a]: [f32; 2]) -> Option<(f32, f32)> {
    let sq = l * l + a * a;
    if !(sq.is_finite() && sq > 1e-12) {
        return None;
    }
    let n = crate::control::law::sqrt(sq);
    Some((l / n, a / n))
}

impl Network<'_, '_> {
    /// The network's raw outputs `(linear, angular)` for `grid` as steering sees them: `None`
    /// for an empty grid, which the network is never run on (the line is lost), or when the
    /// engine fails.
    pub fn steering_output(&mut self, grid: &Grid) -> Option<[f32; 2]> {
        if grid.count_ones() == 0 {
            return None;
        }
        let mut out = [0f32; 2];
        self.run(grid, &mut out).ok()?;
        Some(out)
    }
}

/// A network steers with its output renormalised onto the unit circle; an empty grid (or an
/// output without a direction) means the line is lost ([`Network::steering_output`]).
impl Steer for Network<'_, '_> {
    fn steer(&mut self, grid: &Grid, _now: Instant) -> Option<(f32, f32)> {
        self.steering_output(grid).and_then(unit_direction)
    }

    fn reference(&self) -> Option<(f32, f32)> {
        Some(LABEL_SPEEDS)
    }
}

/// What one step did, for logging and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StepReport {
    /// The safety state after the step.
    pub state: State,
    /// What the safety machine asked for.
    pub action: Action,
    /// A change of state, with its reason.
    pub transition: Option<Transition>,
    /// The wheel speeds commanded (zero when stopped).
    pub command: WheelSpeeds,
    /// Whether a new frame was processed.
    pub new_frame: bool,
    /// The steering direction from this frame, if any.
    pub direction: Option<(f32, f32)>,
    /// A frame that could not be preprocessed (treated as no frame).
    pub frame_error: Option<PreprocessError>,
    /// Whether the new frame's grid showed a line, and if not why (`None` without a new frame).
    pub sight: Option<Sight>,
}

/// Preprocessing, steering, control and safety for one robot.
pub struct Guide<S, const MAX_W: usize = 640, const MAX_COLORS: usize = 1, const MAX_K: usize = 5> {
    pre: Preprocessor<MAX_W, MAX_COLORS, MAX_K>,
    config: Config,
    trees: TreeSet,
    selector: ColorSelector,
    steer: S,
    robot: RobotConfig,
    shaper: Shaper,
    safety: Safety,
    last_frame: Option<Instant>,
    last_step: Option<Instant>,
    /// When the shaper's output last went to the wheels; `None` while they stand (after a
    /// stop, a fault, a freeze, or before the first command), so the next command ramps up
    /// from zero as at start-up.
    last_command: Option<Instant>,
    /// A step later than this after the previous one (s) is a freeze: the drive's watchdog
    /// has stopped the motors meanwhile.
    watchdog_s: Option<f32>,
    line_visible: bool,
    /// The line rule's memory of the last line seen.
    tracker: LineTracker,
    /// The speed factor for the curve in the last tracked grid ([`RobotConfig::ahead_factor`]).
    ahead: f32,
    /// +1 when the line was last steered towards on the left, -1 on the right.
    last_side: f32,
    target: WheelSpeeds,
    estop_active_low: bool,
}

impl<S: Steer, const MAX_W: usize, const MAX_COLORS: usize, const MAX_K: usize>
    Guide<S, MAX_W, MAX_COLORS, MAX_K>
{
    /// A guide following `follow` among `trees`, steering with `steer`.
    pub fn new(
        config: Config,
        trees: TreeSet,
        follow: Follow,
        steer: S,
        robot: RobotConfig,
    ) -> Self {
        Guide {
            pre: Preprocessor::new(),
            config,
            trees,
            selector: ColorSelector::new(follow),
            steer,
            robot,
            shaper: Shaper::default(),
            safety: Safety::new(robot.hold_s, robot.stale_s).with_search(robot.search_duration_s()),
            last_frame: None,
            last_step: None,
            last_command: None,
            watchdog_s: None,
            line_visible: false,
            tracker: LineTracker::new(),
            ahead: 1.0,
            last_side: 1.0,
            target: WheelSpeeds::ZERO,
            estop_active_low: false,
        }
    }

    /// Treat a low e-stop input as pressed (default: high = pressed).
    pub fn with_estop_active_low(mut self, active_low: bool) -> Self {
        self.estop_active_low = active_low;
        self
    }

    /// The drive's own watchdog, seconds (the Roboteq's `^RWD`): a step that comes more than
    /// this after the previous one finds the motors stopped by it, so the wheels restart from
    /// zero, ramped, rather than at the speed they had before the freeze. Default: none.
    pub fn with_drive_watchdog(mut self, period_s: f32) -> Self {
        self.watchdog_s = (period_s.is_finite() && period_s > 0.0).then_some(period_s);
        self
    }

    /// Forgets the wheels' speed: the next command ramps up from zero, as at start-up. For a
    /// caller that knows the motors were stopped behind the guide's back (a controller set up
    /// again); stops, faults and freezes the guide sees itself do this already.
    pub fn restart_from_standstill(&mut self) {
        self.shaper.halt();
        self.last_command = None;
    }

    /// The steering policy.
    pub fn steering(&mut self) -> &mut S {
        &mut self.steer
    }

    /// The safety state.
    pub fn state(&self) -> State {
        self.safety.state()
    }

    /// Clears a latched drive or camera fault; the guide resumes when the line is seen, from
    /// standstill ([`Guide::restart_from_standstill`]).
    pub fn clear_fault(&mut self) {
        self.safety.clear_fault();
        self.restart_from_standstill();
    }

    /// One iteration of the loop at time `now`.
    pub fn step<C: Camera, D: Drive, E: InputPin>(
        &mut self,
        now: Instant,
        camera: &mut C,
        drive: &mut D,
        estop: &mut E,
    ) -> StepReport {
        // An unreadable e-stop input counts as pressed.
        let estop = match estop.is_high() {
            Ok(high) => high != self.estop_active_low,
            Err(_) => true,
        };
        let mut fault = None;
        let mut new_frame = false;
        let mut direction = None;
        let mut frame_error = None;
        let mut sight = None;
        match camera.poll_frame(now) {
            Ok(captured) => {
                let trees = self.trees.trees();
                let (first, count) = match self.selector.current() {
                    _ if trees.len() <= MAX_COLORS => (0, trees.len()),
                    Some(i) => (i.min(trees.len().saturating_sub(1)), 1),
                    None => (0, 1),
                };
                match self
                    .pre
                    .process(&captured.frame, &trees[first..first + count], &self.config)
                {
                    Ok(out) => {
                        let counts: [u32; 8] = out.line_pixel_counts();
                        let pick = if count == 1 {
                            0
                        } else {
                            self.selector.select(&counts[..count])
                        };
                        if let Some(grid) = out.grid(pick) {
                            let following = self.safety.state() == State::Following;
                            // A stopped robot takes the line wherever it comes back.
                            if matches!(self.safety.state(), State::Stopped(_)) {
                                self.tracker.forget_exit();
                            }
                            let (seen, grid) =
                                self.tracker.track(&self.robot.line, grid, following);
                            sight = Some(seen);
                            if seen.is_seen() {
                                direction = self.steer.steer(&grid, captured.timestamp);
                                self.ahead =
                                    self.steer.speed_factor(&grid, &self.robot).clamp(0.0, 1.0);
                            }
                            if let Some((_, a)) = direction
                                && a != 0.0
                            {
                                self.last_side = a.signum();
                            }
                        }
                        new_frame = true;
                        self.last_frame = Some(captured.timestamp);
                        self.line_visible = direction.is_some();
                    }
                    Err(e) => frame_error = Some(e),
                }
            }
            Err(nb::Error::WouldBlock) => {}
            Err(nb::Error::Other(e)) => fault = Some(Reason::Camera(e.kind())),
        }
        let frozen = match (self.last_step, self.watchdog_s) {
            (Some(t), Some(limit)) => now.seconds_since(t) > limit,
            _ => false,
        };
        if frozen {
            self.restart_from_standstill();
        }
        self.last_step = Some(now);
        // The acceleration limit counts from the last command the wheels got: from a
        // standstill the first command is the shaper's start (zero), as at start-up.
        let dt = self.last_command.map_or(0.0, |t| now.seconds_since(t));
        let inputs = Inputs {
            last_frame: self.last_frame,
            line_visible: self.line_visible,
            new_frame,
            estop,
            fault,
            stopped: self.shaper.output().is_stopped(),
        };
        let (mut action, mut transition) = self.safety.update(now, inputs);
        let mut command = self.command(action, direction, dt);
        let result = if action == Action::Stop {
            self.last_command = None;
            drive.stop(now)
        } else {
            self.last_command = Some(now);
            drive.set_wheels(command, now)
        };
        if let Err(e) = result {
            let inputs = Inputs {
                fault: Some(Reason::Drive(e.kind())),
                ..inputs
            };
            let (a, t) = self.safety.update(now, inputs);
            action = a;
            transition = t.or(transition);
            self.restart_from_standstill();
            command = WheelSpeeds::ZERO;
            // Best effort: the drive just failed, but try to stop it anyway.
            let _ = drive.stop(now);
        }
        StepReport {
            state: self.safety.state(),
            action,
            transition,
            command,
            new_frame,
            direction,
            frame_error,
            sight,
        }
    }

    fn command(&mut self, action: Action, direction: Option<(f32, f32)>, dt: f32) -> WheelSpeeds {
        match action {
            Action::Follow => {
                if let Some((l, a)) = direction {
                    let t = match self.steer.reference() {
                        Some(r) => wheel_targets_at(l, a, r, &self.robot),
                        None => wheel_targets(l, a, &self.robot),
                    };
                    // Both wheels scaled: slower, on the same curvature.
                    self.target = WheelSpeeds {
                        left_rpm: t.left_rpm * self.ahead,
                        right_rpm: t.right_rpm * self.ahead,
                    };
                }
                self.shaper.next(self.target, dt, &self.robot)
            }
            Action::Hold => self.shaper.next(self.target, dt, &self.robot),
            Action::Search => {
                let turn = (self.robot.search_w / self.robot.w_max).min(1.0);
                self.target = wheel_targets(0.0, self.last_side * turn, &self.robot);
                self.shaper.next(self.target, dt, &self.robot)
            }
            Action::Decelerate => {
                self.target = WheelSpeeds::ZERO;
                self.shaper.decelerate(dt, &self.robot)
            }
            Action::Stop => {
                self.target = WheelSpeeds::ZERO;
                self.shaper.halt()
            }
        }
    }
}
