//! `trajguide drive`: the robot's loop, live — camera frames through [`Guide::step`] to the
//! Roboteq driver, one step per frame.
//!
//! This slice replays a directory of frames ([`FileCamera`]; V4L2 capture is not implemented
//! yet) and drives `--motor none`: the real [`Roboteq`] driver runs over a port that keeps
//! what is written and answers `+` to every command, so `--dry-run` prints the exact bytes a
//! controller would get each cycle. A serial port is refused for now.
//!
//! Every change of the guide's state is printed with its reason; one status line (frame rate,
//! camera-to-command latency, state, wheel RPM) is refreshed in place when stderr is a terminal.
//! The end of the frames, `--frames N` or any fault ends the run, and the motors are stopped
//! (`!MS 1`, `!MS 2`) before the command returns. Ctrl-C is not caught (no signal crate is a
//! dependency yet): it kills the process, and on a real controller the serial watchdog
//! (`^RWD`, armed at start) stops the motors.

use std::collections::VecDeque;
use std::convert::Infallible;
use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use trajguide_core::control::RobotConfig;
use trajguide_core::control::baseline::Baseline;
use trajguide_core::control::safety::{Reason, State};
use trajguide_core::guide::{Guide, Steer};
use trajguide_core::hal::{Drive as _, Instant, WheelSpeeds};
use trajguide_core::roboteq::{self, Roboteq};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, TreeSet};
use trajguide_hal_linux::camera::{self, FileCamera, FileCameraConfig};
use trajguide_hal_linux::files::RawSpec;

use super::sim::{self, Controller};

/// Longest sleep between two steps: the safety checks (stale frames) run at least this often.
const MAX_IDLE: Duration = Duration::from_millis(50);

/// Options of `trajguide drive`.
#[derive(Clone, Debug)]
pub struct DriveOptions {
    /// A directory of frames, `auto` or `/dev/videoN`.
    pub camera: String,
    /// `none` or a serial port.
    pub motor: String,
    /// A shipped model's name, `baseline` or a `.tgm` file.
    pub model: String,
    /// Colour tree JSON.
    pub tree: PathBuf,
    /// Robot config JSON.
    pub config: Option<PathBuf>,
    /// Replay frame rate.
    pub fps: f32,
    /// Replay the frames again after the last.
    pub looping: bool,
    /// Size of raw frame files.
    pub raw: RawSpec,
    /// Print the bytes sent to the controller every cycle.
    pub dry_run: bool,
    /// JSONL log, one object per cycle (appended).
    pub log: Option<PathBuf>,
    /// Stop after this many frames.
    pub frames: Option<u64>,
}

/// Runs the command; the live lines go to stdout as they happen, the summary is returned.
pub fn run(o: &DriveOptions) -> Result<String> {
    if o.motor != "none" {
        bail!(
            "--motor {}: serial port support is not wired into drive yet (use --motor none)",
            o.motor
        );
    }
    let robot = match &o.config {
        Some(p) => {
            let b = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
            RobotConfig::from_json(&b).map_err(|e| anyhow!("{}: {e}", p.display()))?
        }
        None => RobotConfig::default(),
    };
    let trees = sim::read_tree(&o.tree)?;
    let controller = Controller::parse(&o.model)?;
    let mut config = FileCameraConfig::default();
    config.fps = o.fps;
    config.looping = o.looping;
    config.raw = o.raw;
    let camera = camera::open(&o.camera, config)?;
    let log = match &o.log {
        Some(p) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .with_context(|| format!("cannot open log {}", p.display()))?,
        ),
        None => None,
    };
    let mut run = Run {
        o,
        robot,
        camera,
        motor: Roboteq::new(DryPort::default(), roboteq::Config::default()),
        log,
        out: std::io::stdout(),
        status: std::io::stderr().is_terminal(),
    };
    match controller {
        Controller::Baseline => run.drive(Baseline::default(), &trees),
        Controller::Expert => bail!("the expert needs the simulator; use a model or baseline"),
        Controller::Model(bytes) => {
            sim::with_network(&bytes, &trees, |net| run.drive(net, &trees))?
        }
    }
}

/// How a run ended.
enum End {
    /// Normally (end of the frames, frame limit), with the reason.
    Done(String),
    /// On a fault, with the reason.
    Fault(String),
}

struct Run<'a> {
    o: &'a DriveOptions,
    robot: RobotConfig,
    camera: FileCamera,
    motor: Roboteq<DryPort>,
    log: Option<std::fs::File>,
    out: std::io::Stdout,
    status: bool,
}

/// Figures of a run, for the status line and the summary.
#[derive(Default)]
struct Stats {
    frames: u64,
    frame_interval_s: Option<f32>,
    last_frame: Option<Instant>,
    latency_ms: f32,
    latency_sum_ms: f64,
    latency_max_ms: f32,
    last_status: Option<Instant>,
}

impl Run<'_> {
    fn drive<S: Steer>(&mut self, steer: S, trees: &TreeSet) -> Result<String> {
        let mut guide: Box<Guide<S, 640, 1, 5>> = Box::new(Guide::new(
            Config::new(),
            trees.clone(),
            Follow::Index(0),
            steer,
            self.robot,
        ));
        let mut stats = Stats::default();
        let ended = self.cycles(&mut guide, &mut stats);
        // Whatever happened, the motors stop before the command returns.
        let now = self.camera.now();
        let stopped = self.motor.at(now).stop();
        let tx = std::mem::take(&mut self.motor.serial_mut().written);
        if self.status {
            eprintln!();
        }
        let mut s = String::new();
        if self.o.dry_run {
            writeln!(s, "{} tx {}", secs(now), tx.escape_ascii())?;
        }
        let end = match (ended, stopped) {
            (Ok(end), Ok(())) => end,
            (ended, stopped) => {
                print!("{s}");
                stopped.map_err(|e| anyhow!("stopping the motors: {e}"))?;
                return ended.map(|_| String::new());
            }
        };
        let reason = match &end {
            End::Done(r) | End::Fault(r) => r.clone(),
        };
        writeln!(s, "{} stopped: {reason}", secs(now))?;
        writeln!(
            s,
            "drove {} frames in {:.1} s ({} dropped); latency mean {:.1} ms, max {:.1} ms",
            stats.frames,
            now.seconds_since(Instant(0)),
            self.camera.dropped(),
            stats.latency_sum_ms / stats.frames.max(1) as f64,
            stats.latency_max_ms
        )?;
        match end {
            End::Done(_) => Ok(s),
            End::Fault(r) => {
                print!("{s}");
                bail!("stopped on a fault: {r}")
            }
        }
    }

    /// Steps until the run ends.
    fn cycles<S: Steer>(
        &mut self,
        guide: &mut Guide<S, 640, 1, 5>,
        stats: &mut Stats,
    ) -> Result<End> {
        let mut estop = NoEStop;
        let now = self.camera.now();
        self.motor
            .setup(now)
            .map_err(|e| anyhow!("motor setup: {e}"))?;
        loop {
            let now = self.camera.now();
            let r = guide.step(
                now,
                &mut self.camera.at(now),
                &mut self.motor.at(now),
                &mut estop,
            );
            let done = self.camera.now();
            let tx = std::mem::take(&mut self.motor.serial_mut().written);
            let mut lines = String::new();
            if self.o.dry_run && !tx.is_empty() {
                writeln!(lines, "{} tx {}", secs(now), tx.escape_ascii())?;
            }
            let latency_ms = match (r.new_frame, self.camera.last_timestamp()) {
                (true, Some(ts)) => {
                    let ms = done.seconds_since(ts) * 1e3;
                    stats.record_frame(ts, ms);
                    Some(ms)
                }
                _ => None,
            };
            if let Some(e) = &r.frame_error {
                writeln!(lines, "{} frame skipped: {e}", secs(now))?;
            }
            if let Some(t) = r.transition {
                writeln!(lines, "{} {}", secs(now), self.describe(t.to))?;
            }
            if !lines.is_empty() {
                self.status_clear();
                self.out.write_all(lines.as_bytes())?;
                self.out.flush()?;
            }
            self.log_cycle(now, &r, latency_ms)?;
            self.status_line(done, &r.state, r.command, stats);
            match r.state {
                State::Stopped(Reason::Camera(_)) => {
                    let detail = self
                        .camera
                        .last_error()
                        .unwrap_or("camera error")
                        .to_owned();
                    return Ok(if self.camera.ended() {
                        End::Done(detail)
                    } else {
                        End::Fault(detail)
                    });
                }
                State::Stopped(reason @ Reason::Drive(_)) => {
                    return Ok(End::Fault(reason.to_string()));
                }
                _ => {}
            }
            if let Some(n) = self.o.frames
                && self.camera.delivered() >= n
            {
                return Ok(End::Done(format!("--frames {n} reached")));
            }
            let wake = self.camera.next_due().map_or(MAX_IDLE, |due| {
                Duration::from_micros(due.0.saturating_sub(self.camera.now().0)).min(MAX_IDLE)
            });
            std::thread::sleep(wake);
        }
    }

    /// A state as printed; a camera stop in the camera's own words (the guide keeps only the
    /// error's kind).
    fn describe(&self, to: State) -> String {
        match (to, self.camera.last_error()) {
            (State::Stopped(Reason::Camera(_)), Some(e)) => format!("stopped: {e}"),
            _ => state_text(to),
        }
    }

    fn log_cycle(
        &mut self,
        now: Instant,
        r: &trajguide_core::guide::StepReport,
        latency_ms: Option<f32>,
    ) -> Result<()> {
        let Some(log) = &mut self.log else {
            return Ok(());
        };
        let (v, w) = body_speeds(r.command, &self.robot);
        let mut line = serde_json::json!({
            "t": now.seconds_since(Instant(0)),
            "state": state_text(r.state),
            "v": v,
            "w": w,
            "rpm_left": r.command.left_rpm,
            "rpm_right": r.command.right_rpm,
            "latency_ms": latency_ms,
            "new_frame": r.new_frame,
        })
        .to_string();
        line.push('\n');
        // One write per line: a crash loses at most the line being written.
        log.write_all(line.as_bytes())
            .context("writing the drive log")
    }

    fn status_line(&mut self, now: Instant, state: &State, cmd: WheelSpeeds, stats: &mut Stats) {
        if !self.status
            || stats
                .last_status
                .is_some_and(|t| now.seconds_since(t) < 0.1)
        {
            return;
        }
        stats.last_status = Some(now);
        let fps = stats.frame_interval_s.map_or(0.0, |dt| 1.0 / dt.max(1e-6));
        eprint!(
            "\r\x1b[K{fps:5.1} fps  latency {:6.1} ms  {:<34}  rpm L {:7.1} R {:7.1}",
            stats.latency_ms,
            state_text(*state),
            cmd.left_rpm,
            cmd.right_rpm
        );
    }

    fn status_clear(&self) {
        if self.status {
            eprint!("\r\x1b[K");
        }
    }
}

impl Stats {
    fn record_frame(&mut self, captured: Instant, latency_ms: f32) {
        if let Some(prev) = self.last_frame {
            let dt = captured.seconds_since(prev);
            self.frame_interval_s = Some(match self.frame_interval_s {
                Some(avg) => 0.8 * avg + 0.2 * dt,
                None => dt,
            });
        }
        self.last_frame = Some(captured);
        self.frames += 1;
        self.latency_ms = latency_ms;
        self.latency_sum_ms += f64::from(latency_ms);
        self.latency_max_ms = self.latency_max_ms.max(latency_ms);
    }
}

/// Seconds on the run's clock, as printed.
fn secs(t: Instant) -> String {
    format!("{:.3} s", t.seconds_since(Instant(0)))
}

fn state_text(s: State) -> String {
    match s {
        State::Following => "following".into(),
        State::LineLost { .. } => "line lost".into(),
        State::Stopped(r) => format!("stopped: {r}"),
    }
}

/// Linear (m/s) and angular (rad/s, positive = left) speed of wheel speeds.
fn body_speeds(c: WheelSpeeds, robot: &RobotConfig) -> (f32, f32) {
    let to_mps = std::f32::consts::PI * robot.wheel_diameter / 60.0;
    let (l, r) = (c.left_rpm * to_mps, c.right_rpm * to_mps);
    ((l + r) / 2.0, (r - l) / robot.track_width)
}

/// The serial port of `--motor none`: keeps what the driver writes and answers `+` to every
/// command, as a controller with echo off does.
#[derive(Default)]
struct DryPort {
    written: Vec<u8>,
    replies: VecDeque<u8>,
}

impl embedded_hal_nb::serial::ErrorType for DryPort {
    type Error = Infallible;
}

impl embedded_hal_nb::serial::Read<u8> for DryPort {
    fn read(&mut self) -> nb::Result<u8, Infallible> {
        self.replies.pop_front().ok_or(nb::Error::WouldBlock)
    }
}

impl embedded_hal_nb::serial::Write<u8> for DryPort {
    fn write(&mut self, byte: u8) -> nb::Result<(), Infallible> {
        self.written.push(byte);
        if byte == b'\r' {
            self.replies.extend(b"+\r");
        }
        Ok(())
    }

    fn flush(&mut self) -> nb::Result<(), Infallible> {
        Ok(())
    }
}

/// No e-stop input wired: never pressed.
struct NoEStop;

impl embedded_hal::digital::ErrorType for NoEStop {
    type Error = Infallible;
}

impl embedded_hal::digital::InputPin for NoEStop {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(false)
    }

    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
}
