//! Teleoperation for `trajguide record`: keys change a latched command, as in ROS's
//! `teleop_twist_keyboard`.
//!
//! | key | effect |
//! |---|---|
//! | ↑ or `w` | linear speed + 0.1 · `v_max` (up to `v_max`) |
//! | ↓ or `s` | linear speed − 0.1 · `v_max` (down to −`v_max`) |
//! | ← or `a` | angular speed + 0.1 · `w_max` (turn left) |
//! | → or `d` | angular speed − 0.1 · `w_max` (turn right) |
//! | space | stop: both speeds 0 |
//! | `b` | mark the last seconds bad (soft delete) |
//! | `q`, Esc or Ctrl-C | stop recording |
//!
//! [`Keyboard`] reads the terminal in raw mode (restored when it is dropped, also on an error
//! or a panic); [`Script`] plays keys from a file at given times, for tests and for replaying a
//! session: one `SECONDS KEY` per line (`KEY` = up, down, left, right, stop, bad, quit; `#`
//! starts a comment), times counted from the start of the recording.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};

/// What a key asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    /// Faster forward.
    Up,
    /// Slower, then backwards.
    Down,
    /// More to the left.
    Left,
    /// More to the right.
    Right,
    /// Both speeds to 0.
    Stop,
    /// Mark the last seconds bad.
    Bad,
    /// End the recording.
    Quit,
}

impl Key {
    fn parse(word: &str) -> Option<Key> {
        Some(match word {
            "up" => Key::Up,
            "down" => Key::Down,
            "left" => Key::Left,
            "right" => Key::Right,
            "stop" => Key::Stop,
            "bad" => Key::Bad,
            "quit" => Key::Quit,
            _ => return None,
        })
    }
}

/// Step of one key press, as a fraction of `v_max` / `w_max`.
pub const STEP: f32 = 0.1;

/// The latched command, as fractions of `v_max` and `w_max`, each in [-1, 1].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// Linear speed / `v_max`.
    pub linear: f32,
    /// Angular speed / `w_max` (positive = left).
    pub angular: f32,
}

impl Command {
    /// Applies a speed key; other keys leave the command as it is.
    pub fn apply(&mut self, key: Key) {
        let step = |x: f32, d: f32| ((x + d) * 10.0).round().clamp(-10.0, 10.0) / 10.0;
        match key {
            Key::Up => self.linear = step(self.linear, STEP),
            Key::Down => self.linear = step(self.linear, -STEP),
            Key::Left => self.angular = step(self.angular, STEP),
            Key::Right => self.angular = step(self.angular, -STEP),
            Key::Stop => *self = Command::default(),
            Key::Bad | Key::Quit => {}
        }
    }

    /// The command as a direction of unit length (the dataset's target); (0, 0) when stopped.
    pub fn unit(&self) -> (f32, f32) {
        let n = self.linear.hypot(self.angular);
        if n < 1e-6 {
            (0.0, 0.0)
        } else {
            (self.linear / n, self.angular / n)
        }
    }
}

/// A source of keys.
pub enum Teleop {
    /// The terminal.
    Keyboard(Keyboard),
    /// A file of timed keys.
    Script(Script),
    /// None here: the page of `--web` is the only source (`crate::web::teleop`).
    Web,
}

impl Teleop {
    /// `keyboard`, `script:FILE` or `web`.
    pub fn open(spec: &str) -> Result<Teleop> {
        match spec.strip_prefix("script:") {
            Some(path) => Ok(Teleop::Script(Script::read(Path::new(path))?)),
            None if spec == "keyboard" => Ok(Teleop::Keyboard(Keyboard::open()?)),
            None if spec == "web" => Ok(Teleop::Web),
            None => bail!("--teleop `{spec}`: expected keyboard, script:FILE or web"),
        }
    }

    /// The keys pressed since the last call; `seconds` is the time since the recording began.
    pub fn poll(&mut self, seconds: f32) -> Result<Vec<Key>> {
        match self {
            Teleop::Keyboard(k) => k.poll(),
            Teleop::Script(s) => Ok(s.poll(seconds)),
            Teleop::Web => Ok(Vec::new()),
        }
    }

    /// The line ending for live output: raw mode needs `\r\n`.
    pub fn newline(&self) -> &'static str {
        match self {
            Teleop::Keyboard(_) => "\r\n",
            Teleop::Script(_) | Teleop::Web => "\n",
        }
    }
}

/// The terminal in raw mode; restored on drop.
pub struct Keyboard(());

impl Keyboard {
    fn open() -> Result<Keyboard> {
        use std::io::IsTerminal;
        if !std::io::stdin().is_terminal() {
            bail!("--teleop keyboard needs a terminal on stdin (use script:FILE otherwise)");
        }
        crossterm::terminal::enable_raw_mode().context("cannot put the terminal in raw mode")?;
        Ok(Keyboard(()))
    }

    fn poll(&mut self) -> Result<Vec<Key>> {
        let mut keys = Vec::new();
        while event::poll(Duration::ZERO).context("reading the keyboard")? {
            let Event::Key(k) = event::read().context("reading the keyboard")? else {
                continue;
            };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            let ctrl_c =
                k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c');
            keys.push(match k.code {
                _ if ctrl_c => Key::Quit,
                KeyCode::Up | KeyCode::Char('w') => Key::Up,
                KeyCode::Down | KeyCode::Char('s') => Key::Down,
                KeyCode::Left | KeyCode::Char('a') => Key::Left,
                KeyCode::Right | KeyCode::Char('d') => Key::Right,
                KeyCode::Char(' ') => Key::Stop,
                KeyCode::Char('b') => Key::Bad,
                KeyCode::Char('q') | KeyCode::Esc => Key::Quit,
                _ => continue,
            });
        }
        Ok(keys)
    }
}

impl Drop for Keyboard {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

/// Keys at times, from a file.
pub struct Script {
    keys: VecDeque<(f32, Key)>,
}

impl Script {
    /// Reads a script (see the module docs).
    pub fn read(path: &Path) -> Result<Script> {
        let text = crate::paths::read_to_string(path)?;
        Script::parse(&text).with_context(|| format!("teleop script {}", path.display()))
    }

    /// Parses script text.
    pub fn parse(text: &str) -> Result<Script> {
        let mut keys = VecDeque::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut words = line.split_whitespace();
            let (Some(t), Some(k), None) = (words.next(), words.next(), words.next()) else {
                bail!("line {}: expected `SECONDS KEY`, got `{line}`", n + 1);
            };
            let t: f32 = t
                .parse()
                .ok()
                .filter(|t: &f32| t.is_finite() && *t >= 0.0)
                .with_context(|| format!("line {}: `{t}` is not a time in seconds", n + 1))?;
            let key = Key::parse(k).with_context(|| {
                format!(
                    "line {}: `{k}` is not up, down, left, right, stop, bad or quit",
                    n + 1
                )
            })?;
            if keys.back().is_some_and(|&(last, _)| t < last) {
                bail!("line {}: times must not go backwards", n + 1);
            }
            keys.push_back((t, key));
        }
        if keys.is_empty() {
            bail!("no keys: a script has one `SECONDS KEY` line per key");
        }
        Ok(Script { keys })
    }

    fn poll(&mut self, seconds: f32) -> Vec<Key> {
        let mut due = Vec::new();
        while self.keys.front().is_some_and(|&(t, _)| t <= seconds) {
            due.extend(self.keys.pop_front().map(|(_, k)| k));
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_latch_in_tenths_and_clamp() {
        let mut c = Command::default();
        for _ in 0..3 {
            c.apply(Key::Up);
        }
        c.apply(Key::Left);
        assert_eq!((c.linear, c.angular), (0.3, 0.1));
        let (l, a) = c.unit();
        assert!((l - 0.3 / 0.1f32.hypot(0.3)).abs() < 1e-6 && (a * a + l * l - 1.0).abs() < 1e-6);
        for _ in 0..15 {
            c.apply(Key::Right);
        }
        assert_eq!(c.angular, -1.0);
        c.apply(Key::Stop);
        assert_eq!(c.unit(), (0.0, 0.0));
    }

    #[test]
    fn scripts_play_keys_when_due_and_name_bad_lines() {
        let mut s = Script::parse("# a comment\n0 up\n0.5 left # turn\n1.0 quit\n").unwrap();
        assert_eq!(s.poll(0.0), [Key::Up]);
        assert_eq!(s.poll(0.4), []);
        assert_eq!(s.poll(2.0), [Key::Left, Key::Quit]);
        for (text, want) in [
            ("0 jump\n", "`jump`"),
            ("x up\n", "`x`"),
            ("1 up\n0 up\n", "backwards"),
            ("1\n", "SECONDS KEY"),
        ] {
            let e = Script::parse(text).err().expect(text).to_string();
            assert!(e.contains(want), "{text}: {e}");
        }
    }
}
