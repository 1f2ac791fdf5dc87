//! The safety state machine (`docs/control.md`). It reads no clock: every call passes `now`.
//!
//! | state | robot | leaves when |
//! |---|---|---|
//! | `Following` | drives the new command | line lost, stale frames, e-stop, drive error |
//! | `LineLost` | repeats the last command for `hold_s`, then searches (turns towards the line's last side) for the search time if one is set, then slows at `decel_rpm_s` | line back (→ Following) |
//! | `Stopped(reason)` | motors stopped | the reason clears: frames flow again, line back, e-stop released; a drive error latches until [`Safety::clear_fault`] |
//!
//! Every change of state is returned as a [`Transition`] with its reason, for the caller to log.

use crate::hal::{ErrorKind, Instant};

/// Why the robot is not simply following.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Reason {
    /// No line cell in the grid.
    LineLost,
    /// Held and slowed down to a stop without seeing the line again.
    LineLostTimeout,
    /// No camera frame for longer than `stale_s`.
    StaleFrame,
    /// The e-stop input is active.
    EStop,
    /// The drive reported an error.
    Drive(ErrorKind),
    /// The camera reported an error.
    Camera(ErrorKind),
    /// Back to normal.
    Resumed,
}

impl core::fmt::Display for Reason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Reason::LineLost => f.write_str("line lost"),
            Reason::LineLostTimeout => f.write_str("line lost: held and slowed to a stop"),
            Reason::StaleFrame => f.write_str("stale camera frame"),
            Reason::EStop => f.write_str("e-stop"),
            Reason::Drive(k) => write!(f, "drive: {k}"),
            Reason::Camera(k) => write!(f, "camera: {k}"),
            Reason::Resumed => f.write_str("resumed"),
        }
    }
}

/// The state of the machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum State {
    /// Driving on the line.
    Following,
    /// Line not seen since the given time.
    LineLost {
        /// When it was last seen.
        since: Instant,
    },
    /// Motors stopped for a reason.
    Stopped(Reason),
}

/// A change of state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Transition {
    /// When.
    pub at: Instant,
    /// From.
    pub from: State,
    /// To.
    pub to: State,
    /// Why.
    pub reason: Reason,
}

/// What the guide should command now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Action {
    /// Use the new command.
    Follow,
    /// Repeat the last command.
    Hold,
    /// Turn in place towards the side the line was last seen on.
    Search,
    /// Slow down towards zero.
    Decelerate,
    /// Stop the motors now.
    Stop,
}

/// What the guide observed this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Inputs {
    /// Capture time of the newest frame so far (`None` before the first one).
    pub last_frame: Option<Instant>,
    /// Whether the newest frame shows the line (only meaningful with a new frame).
    pub line_visible: bool,
    /// Whether a new frame was processed this step.
    pub new_frame: bool,
    /// E-stop input active.
    pub estop: bool,
    /// A device error this step.
    pub fault: Option<Reason>,
    /// Whether the commanded speed has reached zero (for the end of a line-lost slow-down).
    pub stopped: bool,
}

/// The safety state machine.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Safety {
    state: State,
    hold_s: f32,
    stale_s: f32,
    search_s: f32,
    latched: Option<Reason>,
}

impl Safety {
    /// A machine that starts stopped until the first frame shows the line.
    pub fn new(hold_s: f32, stale_s: f32) -> Safety {
        Safety {
            state: State::Stopped(Reason::StaleFrame),
            hold_s,
            stale_s,
            search_s: 0.0,
            latched: None,
        }
    }

    /// With a search of `search_s` seconds after the hold (0: none).
    pub fn with_search(mut self, search_s: f32) -> Safety {
        self.search_s = search_s;
        self
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Clears a latched drive or camera fault (after the caller has dealt with it).
    pub fn clear_fault(&mut self) {
        self.latched = None;
    }

    /// Advances the machine; returns the action and the transition, if the state changed.
    pub fn update(&mut self, now: Instant, i: Inputs) -> (Action, Option<Transition>) {
        let from = self.state;
        if let Some(f) = i.fault {
            self.latched = Some(f);
        }
        let stale = i
            .last_frame
            .is_none_or(|t| now.seconds_since(t) > self.stale_s);
        let (to, reason) = if let Some(f) = self.latched {
            (State::Stopped(f), f)
        } else if i.estop {
            (State::Stopped(Reason::EStop), Reason::EStop)
        } else if stale {
            (State::Stopped(Reason::StaleFrame), Reason::StaleFrame)
        } else if i.new_frame && i.line_visible {
            (State::Following, Reason::Resumed)
        } else {
            match from {
                State::Following if i.new_frame => {
                    (State::LineLost { since: now }, Reason::LineLost)
                }
                State::LineLost { since }
                    if i.stopped && now.seconds_since(since) > self.hold_s + self.search_s =>
                {
                    (
                        State::Stopped(Reason::LineLostTimeout),
                        Reason::LineLostTimeout,
                    )
                }
                // Stopped for a reason that has cleared but no line yet: stay stopped, now
                // because the line is missing.
                State::Stopped(r) if r != Reason::LineLostTimeout && r != Reason::LineLost => {
                    (State::Stopped(Reason::LineLost), Reason::LineLost)
                }
                s => (s, Reason::Resumed),
            }
        };
        self.state = to;
        let action = match to {
            State::Following => Action::Follow,
            State::LineLost { since } if now.seconds_since(since) <= self.hold_s => Action::Hold,
            State::LineLost { since }
                if now.seconds_since(since) <= self.hold_s + self.search_s =>
            {
                Action::Search
            }
            State::LineLost { .. } => Action::Decelerate,
            State::Stopped(_) => Action::Stop,
        };
        let changed = core::mem::discriminant(&from) != core::mem::discriminant(&to)
            || matches!((from, to), (State::Stopped(a), State::Stopped(b)) if a != b);
        (
            action,
            changed.then_some(Transition {
                at: now,
                from,
                to,
                reason,
            }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(t: u64) -> Instant {
        Instant::from_millis(t)
    }

    fn frame(at: u64, line: bool) -> Inputs {
        Inputs {
            last_frame: Some(ms(at)),
            line_visible: line,
            new_frame: true,
            estop: false,
            fault: None,
            stopped: false,
        }
    }

    #[test]
    fn every_transition_with_a_fake_clock() {
        let mut s = Safety::new(0.5, 0.6);
        assert_eq!(s.state(), State::Stopped(Reason::StaleFrame));
        // First frame with the line: follow.
        let (a, t) = s.update(ms(0), frame(0, true));
        assert_eq!(
            (a, t.unwrap().to, t.unwrap().reason),
            (Action::Follow, State::Following, Reason::Resumed)
        );
        // Line lost: hold, then decelerate, then stopped once the speed is zero.
        let (a, t) = s.update(ms(100), frame(100, false));
        assert_eq!((a, t.unwrap().reason), (Action::Hold, Reason::LineLost));
        assert_eq!(s.update(ms(400), frame(400, false)), (Action::Hold, None));
        assert_eq!(s.update(ms(700), frame(700, false)).0, Action::Decelerate);
        let stopped = Inputs {
            stopped: true,
            ..frame(800, false)
        };
        let (a, t) = s.update(ms(800), stopped);
        assert_eq!(
            (a, t.unwrap().to),
            (Action::Stop, State::Stopped(Reason::LineLostTimeout))
        );
        // Line back: resume.
        assert_eq!(s.update(ms(900), frame(900, true)).0, Action::Follow);
        // Line back during the hold also resumes.
        s.update(ms(1000), frame(1000, false));
        assert_eq!(s.update(ms(1100), frame(1100, true)).0, Action::Follow);
        // Stale frames: stop, resume when frames come back with the line.
        let no_frame = Inputs {
            new_frame: false,
            ..frame(1100, true)
        };
        assert_eq!(s.update(ms(1500), no_frame), (Action::Follow, None));
        let (a, t) = s.update(ms(1800), no_frame);
        assert_eq!((a, t.unwrap().reason), (Action::Stop, Reason::StaleFrame));
        assert_eq!(s.update(ms(1900), frame(1900, true)).0, Action::Follow);
        // E-stop: stop until released.
        let pressed = Inputs {
            estop: true,
            ..frame(2000, true)
        };
        let (a, t) = s.update(ms(2000), pressed);
        assert_eq!((a, t.unwrap().reason), (Action::Stop, Reason::EStop));
        assert_eq!(
            s.update(
                ms(2100),
                Inputs {
                    estop: true,
                    ..frame(2100, true)
                }
            )
            .0,
            Action::Stop
        );
        assert_eq!(s.update(ms(2200), frame(2200, true)).0, Action::Follow);
        // Drive error: stop and stay stopped until the fault is cleared.
        let fault = Inputs {
            fault: Some(Reason::Drive(ErrorKind::Timeout)),
            ..frame(2300, true)
        };
        let (a, t) = s.update(ms(2300), fault);
        assert_eq!(
            (a, t.unwrap().reason),
            (Action::Stop, Reason::Drive(ErrorKind::Timeout))
        );
        assert_eq!(s.update(ms(2400), frame(2400, true)).0, Action::Stop);
        s.clear_fault();
        assert_eq!(s.update(ms(2500), frame(2500, true)).0, Action::Follow);
    }
}
