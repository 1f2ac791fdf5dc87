//! Commands from the page: the same keys as the terminal teleop (so the same latch), an
//! absolute command from the on-screen joystick or a gamepad, the recording switch, and the
//! deadman.
//!
//! The page sends one JSON message per input — `{"key":"up"}` (`up`, `down`, `left`,
//! `right`, `stop`, `bad`, `quit`), `{"joy":[linear, angular]}` (fractions of `v_max` and
//! `w_max`, each in [-1, 1]), `{"record":true}` — and `{"alive":true}` every 100 ms while it
//! is open. Every socket has passed the token check before its first message.
//!
//! **Deadman:** once a page has steered, the command is zeroed ([`Input::Key`] `Stop`) when it
//! closes, and when no message from it came for [`DEADMAN`]: a page that froze, a phone that
//! locked its screen, a Wi-Fi link that died. The page sends a message at least every 0.1 s,
//! so 0.4 s of silence is four missed in a row, and a page that goes away at any moment is
//! stopped within 0.5 s of its going (0.4 s after its last message, plus one loop).

use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::robot::teleop::{Command, Key};

/// Silence from the steering page after which the command is zeroed.
pub const DEADMAN: Duration = Duration::from_millis(400);

/// One thing the page asked for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Input {
    /// A key, exactly as from the terminal teleop.
    Key(Key),
    /// Set the command (joystick, gamepad).
    Set(Command),
    /// Start or stop recording rows.
    Record(bool),
}

/// The commands the pages sent, waiting for the loop.
#[derive(Debug)]
pub struct Teleop {
    enabled: bool,
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    next_id: u64,
    inputs: VecDeque<Input>,
    /// The page that steered last, and when it was last heard from.
    driver: Option<(u64, Instant)>,
}

impl Teleop {
    /// Commands are taken only when `enabled` (the run steers by hand); otherwise only `stop`.
    pub fn new(enabled: bool) -> Teleop {
        Teleop {
            enabled,
            inner: Mutex::new(Inner::default()),
        }
    }

    /// Whether the run takes teleop commands (not only stop).
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A page opened (after its token was checked); its id.
    pub fn connect(&self) -> u64 {
        let mut i = self.lock();
        i.next_id += 1;
        i.next_id
    }

    /// A page closed: if it was steering, the command is zeroed now.
    pub fn disconnect(&self, id: u64) {
        let mut i = self.lock();
        if i.driver.is_some_and(|(d, _)| d == id) {
            i.driver = None;
            i.inputs.push_back(Input::Key(Key::Stop));
        }
    }

    /// One message from page `id`; returns a reply for the page when the message is refused.
    pub fn command(&self, id: u64, text: &str) -> Option<String> {
        self.command_at(id, text, Instant::now())
    }

    fn command_at(&self, id: u64, text: &str, now: Instant) -> Option<String> {
        let Ok(msg) = serde_json::from_str::<serde_json::Value>(text) else {
            return Some(r#"{"error":"not JSON"}"#.into());
        };
        let mut i = self.lock();
        if let Some((d, t)) = &mut i.driver
            && *d == id
        {
            *t = now;
        }
        if msg.get("alive").is_some() {
            return None;
        }
        let input = if let Some(k) = msg.get("key").and_then(|k| k.as_str()) {
            let key = match k {
                "up" => Key::Up,
                "down" => Key::Down,
                "left" => Key::Left,
                "right" => Key::Right,
                "stop" => Key::Stop,
                "bad" => Key::Bad,
                "quit" => Key::Quit,
                _ => return Some(format!(r#"{{"error":"unknown key {k:?}"}}"#)),
            };
            Input::Key(key)
        } else if let Some([l, a]) = msg.get("joy").and_then(|j| {
            let j = j.as_array()?;
            Some([j.first()?.as_f64()?, j.get(1)?.as_f64()?])
        }) {
            let f = |x: f64| {
                if x.is_finite() {
                    x.clamp(-1.0, 1.0) as f32
                } else {
                    0.0
                }
            };
            Input::Set(Command {
                linear: f(l),
                angular: f(a),
            })
        } else if let Some(on) = msg.get("record").and_then(|r| r.as_bool()) {
            Input::Record(on)
        } else {
            return Some(r#"{"error":"unknown message"}"#.into());
        };
        // A stop is taken from any page, and in every mode.
        if !self.enabled && input != Input::Key(Key::Stop) {
            return Some(r#"{"error":"this run takes no teleop (only stop)"}"#.into());
        }
        if input != Input::Key(Key::Stop) {
            i.driver = Some((id, now));
        }
        i.inputs.push_back(input);
        None
    }

    /// The inputs since the last call, with a `Stop` first if the deadman fired.
    pub fn poll(&self) -> Vec<Input> {
        self.poll_at(Instant::now())
    }

    fn poll_at(&self, now: Instant) -> Vec<Input> {
        let mut i = self.lock();
        if i.driver
            .is_some_and(|(_, t)| now.saturating_duration_since(t) >= DEADMAN)
        {
            i.driver = None;
            i.inputs.push_back(Input::Key(Key::Stop));
        }
        i.inputs.drain(..).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_joystick_are_queued_in_order() {
        let t = Teleop::new(true);
        let id = t.connect();
        assert_eq!(t.command(id, r#"{"key":"up"}"#), None);
        assert_eq!(t.command(id, r#"{"joy":[0.5,-2]}"#), None);
        assert_eq!(t.command(id, r#"{"record":false}"#), None);
        assert!(t.command(id, r#"{"key":"jump"}"#).is_some());
        assert!(t.command(id, "up").is_some());
        let set = Command {
            linear: 0.5,
            angular: -1.0,
        };
        assert_eq!(
            t.poll(),
            [Input::Key(Key::Up), Input::Set(set), Input::Record(false)]
        );
        assert_eq!(t.poll(), []);
    }

    #[test]
    fn the_deadman_stops_after_0_4_s_of_silence_and_not_before() {
        let t = Teleop::new(true);
        let id = t.connect();
        let t0 = Instant::now();
        t.command_at(id, r#"{"key":"up"}"#, t0);
        assert_eq!(t.poll_at(t0), [Input::Key(Key::Up)]);
        // Heartbeats keep it alive.
        t.command_at(id, r#"{"alive":true}"#, t0 + Duration::from_millis(300));
        assert_eq!(t.poll_at(t0 + Duration::from_millis(690)), []);
        assert_eq!(
            t.poll_at(t0 + Duration::from_millis(700)),
            [Input::Key(Key::Stop)]
        );
        // Once: the page is no longer steering.
        assert_eq!(t.poll_at(t0 + Duration::from_secs(5)), []);
    }

    #[test]
    fn a_steering_page_that_closes_stops_at_once_a_watching_one_does_not() {
        let t = Teleop::new(true);
        let (driver, watcher) = (t.connect(), t.connect());
        t.command(driver, r#"{"joy":[1,0]}"#);
        t.poll();
        t.disconnect(watcher);
        assert_eq!(t.poll(), []);
        t.disconnect(driver);
        assert_eq!(t.poll(), [Input::Key(Key::Stop)]);
    }

    #[test]
    fn without_teleop_only_stop_is_taken() {
        let t = Teleop::new(false);
        let id = t.connect();
        assert!(t.command(id, r#"{"key":"up"}"#).is_some());
        assert_eq!(t.command(id, r#"{"key":"stop"}"#), None);
        assert_eq!(t.poll(), [Input::Key(Key::Stop)]);
    }
}
