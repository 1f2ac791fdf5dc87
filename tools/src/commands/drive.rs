//! `trajguide drive`: the robot's loop, live — camera frames through [`Guide::step`] to the
//! Roboteq driver, one step per frame.
//!
//! The camera is the D415 over V4L2 (`auto` or `/dev/videoN`) or a directory of frames to
//! replay ([`Source`]); the motor is a serial port
//! or `none` (see [`crate::robot::motor`]: `none` and `--dry-run` run the real driver against
//! an emulated controller in memory, and `--dry-run` prints the exact bytes each cycle instead
//! of sending them).
//!
//! Every change of the guide's state is printed with its reason; one status line (frame rate,
//! camera-to-command latency, state, commanded and measured wheel RPM, battery volts, fault
//! flags) is refreshed in place when stderr is a terminal. The end of the frames, `--frames N`,
//! Ctrl-C / `SIGTERM`, a dead camera or any controller fault ends the run, and the motors are
//! stopped (`!MS 1`, `!MS 2`) before the command returns.
//!
//! A serial port that goes away (USB unplugged) stops the robot (the controller's watchdog,
//! armed at setup, stops the motors as the commands cease) and the loop waits for the port to
//! come back: it reopens it with backoff, sets the controller up again, and the guide resumes
//! when it sees the line. Every other controller error ends the run.

use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use trajguide_core::control::RobotConfig;
use trajguide_core::control::safety::{Reason, State};
use trajguide_core::guide::{Guide, Steer};
use trajguide_core::hal::{Camera as _, Instant, WheelSpeeds};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, TreeSet};
use trajguide_hal_linux::camera::Source;

use crate::assets;
use crate::controller::{self, Controller};
use crate::network::Steering;
use crate::robot::interrupt::{INTERRUPTED, Interrupt};
use crate::robot::motor::{self, Motor};
use crate::robot::{NoEStop, RobotArgs, settings};
use crate::web::{self, Viewer};

/// Longest sleep between two steps: the safety checks (stale frames) run at least this often.
const MAX_IDLE: Duration = Duration::from_millis(50);
/// Pause between two reconnection checks while the motor port is gone.
const RECONNECT_POLL: Duration = Duration::from_millis(20);

/// Options of `trajguide drive`.
#[derive(clap::Args, Clone, Debug)]
pub struct DriveOptions {
    /// Camera, motor, robot.json, frame rate and limits.
    #[command(flatten)]
    pub robot: RobotArgs,
    /// mlp, mlp-f32, cnn, cnn-f32 (shipped), baseline or a .tgm file.
    #[arg(long)]
    pub model: String,
    /// Colour tree JSON the model was trained with.
    #[arg(long)]
    pub tree: PathBuf,
    /// Print the exact bytes for the motor controller every cycle instead of sending them
    /// (the port is not opened).
    #[arg(long)]
    pub dry_run: bool,
    /// Append one JSON object per cycle to this file (JSONL).
    #[arg(long)]
    pub log: Option<PathBuf>,
}

/// Opens the drive log for appending, from a fresh line: a run killed mid-line left a partial
/// line, which stays one (unparsable) line instead of swallowing the first of this run.
fn open_log(p: &std::path::Path) -> Result<std::fs::File> {
    crate::paths::output(p)?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .read(true)
        .open(p)
        .map_err(|e| anyhow!("cannot open log {}: {e}", p.display()))?;
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    if len > 0 {
        use std::io::{Read, Seek, SeekFrom};
        let mut last = [0u8];
        f.seek(SeekFrom::Start(len - 1))
            .and_then(|_| f.read_exact(&mut last))
            .map_err(|e| anyhow!("cannot read log {}: {e}", p.display()))?;
        if last[0] != b'\n' {
            f.write_all(b"\n")
                .map_err(|e| anyhow!("writing the drive log {}: {e}", p.display()))?;
        }
    }
    Ok(f)
}

/// Runs the command; the live lines go to stdout as they happen, the summary is returned.
pub fn run(o: &DriveOptions) -> Result<String> {
    let (robot, motor_settings) = settings::read(o.robot.config.as_deref())?;
    let trees = assets::read_tree(&o.tree)?;
    let controller = Controller::parse(&o.model)?;
    if let Controller::Expert = controller {
        bail!("the expert needs the simulator; use a model or baseline");
    }
    let config = o.robot.preprocess.config()?;
    if let Some(note) = controller.check(&config, &trees)? {
        crate::output::stderr(&format!("{note}\n"));
    }
    let camera = o.robot.open_camera()?;
    let motor = Motor::open(&o.robot.motor, o.dry_run, &motor_settings)?;
    let log = o.log.as_deref().map(open_log).transpose()?;
    let tree = trees.trees().first().context("the tree set is empty")?;
    let web = web::robot::start(&o.robot.web, config, tree, false)?;
    let mut run = Run {
        o,
        robot,
        camera,
        motor,
        interrupt: Interrupt::install()?,
        log,
        status: std::io::stderr().is_terminal(),
        last_state_line: None,
        web,
        stops: Vec::new(),
    };
    match controller {
        Controller::Baseline | Controller::Expert => {
            run.drive(Steering::baseline(), (&config, &trees))
        }
        Controller::Model(bytes) => controller::with_network(&bytes, &config, |net| {
            run.drive(Steering::network(net), (&config, &trees))
        })?,
    }
}

/// How a run ended.
enum End {
    /// Normally (end of the frames, frame limit, Ctrl-C), with the reason.
    Done(String),
    /// On a fault, with the reason.
    Fault(String),
}

struct Run<'a> {
    o: &'a DriveOptions,
    robot: RobotConfig,
    camera: Source,
    motor: Motor,
    interrupt: Interrupt,
    log: Option<std::fs::File>,
    status: bool,
    /// The last state change printed, to not repeat it as the final reason.
    last_state_line: Option<String>,
    /// The live view (`--web`): its stop button ends the run.
    web: Option<Viewer>,
    /// The stops so far, for the page.
    stops: Vec<String>,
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
    fn drive(&mut self, steer: Steering<'_, '_>, pipeline: (&Config, &TreeSet)) -> Result<String> {
        let (config, trees) = pipeline;
        let mut guide: Box<Guide<Steering<'_, '_>, 640, 1, 5>> = Box::new(
            Guide::new(*config, trees.clone(), Follow::Index(0), steer, self.robot)
                .with_drive_watchdog(self.motor.watchdog_s()),
        );
        let mut stats = Stats::default();
        let ended = match self
            .start()
            .and_then(|()| self.cycles(&mut guide, &mut stats))
        {
            // The live lines' reader went away (`drive ... | head`): a fault like any other,
            // said on stderr, not the quiet exit of a command that only prints.
            Err(e) if crate::output::is_stdout_closed(&e) => {
                Ok(End::Fault("stdout was closed".into()))
            }
            other => other,
        };
        // Whatever happened, the motors stop before the command returns.
        let camera = &self.camera;
        let stopped = self.motor.stop_and_settle(&|| camera.now());
        let now = self.camera.now();
        let tx = self.motor.take_written();
        self.status_clear();
        let mut s = String::new();
        if self.o.dry_run {
            writeln!(s, "{} tx {}", secs(now), tx.escape_ascii())?;
        }
        let end = match ended {
            Ok(end) => end,
            // Setup failed before anything moved: that error, and the stop's if it failed too.
            Err(e) => {
                let _ = crate::output::stdout(&s);
                return Err(match stopped {
                    Ok(()) => e,
                    Err(stop) => anyhow!("{e}; stopping the motors: {stop}"),
                });
            }
        };
        let reason = match &end {
            End::Done(r) | End::Fault(r) => r.clone(),
        };
        // The final reason, unless the last state line already said exactly that.
        let last = format!("stopped: {reason}");
        if self.last_state_line.as_deref() != Some(last.as_str()) {
            writeln!(s, "{} {last}", secs(now))?;
        }
        if let Err(stop) = &stopped {
            writeln!(s, "{} the stop command failed too: {stop}", secs(now))?;
        }
        write!(
            s,
            "drove {} frames in {:.1} s ({} dropped); latency mean {:.1} ms, max {:.1} ms",
            stats.frames,
            now.seconds_since(Instant(0)),
            self.camera.dropped(),
            stats.latency_sum_ms / stats.frames.max(1) as f64,
            stats.latency_max_ms,
        )?;
        if self.motor.is_serial() {
            write!(s, "; motor port reopened {} times", self.motor.reconnects())?;
        }
        write!(
            s,
            "; {} bad motor controller replies",
            self.motor.bad_replies()
        )?;
        s.push('\n');
        match (end, stopped) {
            (End::Done(_), Ok(())) => Ok(s),
            (End::Done(r), Err(stop)) => {
                let _ = crate::output::stdout(&s);
                bail!("stopped ({r}), but stopping the motors failed: {stop}")
            }
            (End::Fault(r), Ok(())) => {
                let _ = crate::output::stdout(&s);
                bail!("stopped on a fault: {r}")
            }
            (End::Fault(r), Err(stop)) => {
                let _ = crate::output::stdout(&s);
                bail!("stopped on a fault: {r}; stopping the motors failed too: {stop}")
            }
        }
    }

    /// Sets the controller up; an error ends the command before anything moves.
    fn start(&mut self) -> Result<()> {
        let camera = &self.camera;
        let r = self.motor.setup(&|| camera.now());
        self.print_tx(self.camera.now())?;
        r.map_err(|e| anyhow!("motor setup on {}: {e}", self.motor.name()))
    }

    /// Steps until the run ends.
    fn cycles(
        &mut self,
        guide: &mut Guide<Steering<'_, '_>, 640, 1, 5>,
        stats: &mut Stats,
    ) -> Result<End> {
        let mut estop = NoEStop;
        // Frames the guide has taken, numbered from 1 in the log.
        let mut frames = 0u64;
        loop {
            if self.interrupt.raised() {
                return Ok(End::Done(INTERRUPTED.into()));
            }
            if self.stop_pressed() {
                return Ok(End::Done("the stop button on the page".into()));
            }
            let now = self.camera.now();
            self.motor.tick(now);
            let mut camera = web::robot::Tap {
                inner: &mut self.camera,
                copy: web::robot::watched(self.web.as_ref()),
                taken: None,
            };
            let r = guide.step(now, &mut camera, &mut self.motor, &mut estop);
            let picture = camera.taken.take();
            let done = self.camera.now();
            self.print_tx(now)?;
            let latency_ms = match (r.new_frame, self.camera.last_timestamp()) {
                (true, Some(ts)) => {
                    let ms = done.seconds_since(ts) * 1e3;
                    stats.record_frame(ts, ms);
                    Some(ms)
                }
                _ => None,
            };
            let mut lines = String::new();
            for notice in self.motor.take_notices() {
                writeln!(lines, "{} {notice}", secs(now))?;
            }
            if let Some(e) = &r.frame_error {
                writeln!(lines, "{} frame skipped: {e}", secs(now))?;
            }
            if let Some(t) = r.transition {
                let mut text = self.describe(t.to);
                // Why the line counts as lost: an empty grid, or one that is no line.
                if let (State::LineLost { .. }, Some(sight)) = (t.to, r.sight) {
                    text = format!("{text} ({sight})");
                }
                writeln!(lines, "{} {text}", secs(now))?;
                if let State::Stopped(_) = t.to {
                    self.stops.push(format!("{} {text}", secs(now)));
                }
                self.last_state_line = Some(text);
            }
            self.print(&lines)?;
            let raw = guide.steering().take_raw();
            frames += u64::from(r.new_frame);
            self.log_cycle(now, &r, latency_ms, raw, frames)?;
            if let Some(picture) = picture.filter(|_| r.new_frame) {
                self.publish(now, &r, picture, stats);
            }
            self.status_line(done, &r.state, r.command, stats);
            match r.state {
                State::Stopped(Reason::Camera(_)) => return Ok(self.camera_end()),
                State::Stopped(reason @ Reason::Drive(_)) => {
                    let why = self
                        .motor
                        .last_error()
                        .unwrap_or_else(|| reason.to_string());
                    // Only a serial port that went away is waited for; every other
                    // controller error ends the run.
                    if !self.motor.is_serial() || self.motor.connected() {
                        return Ok(End::Fault(why));
                    }
                    let headline = format!(
                        "motor port lost ({why}); waiting for {} to come back",
                        self.motor.name()
                    );
                    if let Some(end) = self.reconnect(guide, &headline)? {
                        return Ok(end);
                    }
                }
                _ if self.motor.needs_setup() => {
                    // Reopened by itself between two checked commands: set up again first.
                    let headline = format!(
                        "motor port {} was reopened; setting the controller up again",
                        self.motor.name()
                    );
                    if let Some(end) = self.reconnect(guide, &headline)? {
                        return Ok(end);
                    }
                }
                _ => {}
            }
            self.motor.poll_status(now);
            if let Some(end) = self.frame_limit() {
                return Ok(end);
            }
            // Until the next frame is due or ready: one step (and one wheel command) per frame,
            // and at least one per MAX_IDLE for the safety checks.
            self.camera.wait(MAX_IDLE);
        }
    }

    /// Waits for the lost motor port to come back and sets the controller up again; `Some`
    /// if the run ends meanwhile. Frames are read and dropped, so the camera stays live.
    fn reconnect<S: Steer>(
        &mut self,
        guide: &mut Guide<S, 640, 1, 5>,
        headline: &str,
    ) -> Result<Option<End>> {
        self.print(&format!("{} {headline}\n", secs(self.camera.now())))?;
        loop {
            if self.interrupt.raised() {
                return Ok(Some(End::Done(INTERRUPTED.into())));
            }
            let now = self.camera.now();
            if let Err(nb::Error::Other(_)) = self.camera.poll_frame(now) {
                return Ok(Some(self.camera_end()));
            }
            if let Some(end) = self.frame_limit() {
                return Ok(Some(end));
            }
            let camera = &self.camera;
            if self.motor.setup(&|| camera.now()).is_ok() {
                guide.clear_fault();
                self.print(&format!(
                    "{} motor port back: {} reopened and the controller set up again\n",
                    secs(self.camera.now()),
                    self.motor.name()
                ))?;
                return Ok(None);
            }
            std::thread::sleep(RECONNECT_POLL);
        }
    }

    fn camera_end(&self) -> End {
        let detail = self
            .camera
            .last_error()
            .unwrap_or("camera error")
            .to_owned();
        if self.camera.ended() {
            End::Done(detail)
        } else {
            End::Fault(detail)
        }
    }

    fn frame_limit(&self) -> Option<End> {
        self.o
            .robot
            .frame_limit(self.camera.delivered())
            .map(End::Done)
    }

    /// With `--dry-run`, prints what was written to the controller since the last call.
    fn print_tx(&mut self, now: Instant) -> Result<()> {
        let tx = self.motor.take_written();
        if self.o.dry_run && !tx.is_empty() {
            self.print(&format!("{} tx {}\n", secs(now), tx.escape_ascii()))?;
        }
        Ok(())
    }

    /// Prints live lines above the status line.
    fn print(&mut self, lines: &str) -> Result<()> {
        if !lines.is_empty() {
            self.status_clear();
            crate::output::stdout(lines)?;
        }
        Ok(())
    }

    /// A state as printed; a stop in the camera's or the controller's own words (the guide
    /// keeps only the error's kind).
    fn describe(&self, to: State) -> String {
        match to {
            State::Stopped(Reason::Camera(_)) => match self.camera.last_error() {
                Some(e) => format!("stopped: {e}"),
                None => state_text(to),
            },
            State::Stopped(Reason::Drive(_)) => match self.motor.last_error() {
                Some(e) => format!("stopped: {e}"),
                None => state_text(to),
            },
            _ => state_text(to),
        }
    }

    fn log_cycle(
        &mut self,
        now: Instant,
        r: &trajguide_core::guide::StepReport,
        latency_ms: Option<f32>,
        raw: Option<[f32; 2]>,
        frames: u64,
    ) -> Result<()> {
        let Some(log) = &mut self.log else {
            return Ok(());
        };
        let (v, w) = body_speeds(r.command, &self.robot);
        let t = self.motor.telemetry();
        let mut line = serde_json::json!({
            "t": now.seconds_since(Instant(0)),
            "state": state_text(r.state),
            "v": v,
            "w": w,
            "rpm_left": r.command.left_rpm,
            "rpm_right": r.command.right_rpm,
            "latency_ms": latency_ms,
            "new_frame": r.new_frame,
            "frame": r.new_frame.then_some(frames),
            "sight": r.sight.map(|s| s.to_string()),
            "raw": raw,
            "direction": r.direction.map(|(l, a)| [l, a]),
        });
        if let Some(fields) = line.as_object_mut() {
            fields.extend(motor::log_fields(t));
        }
        let mut line = line.to_string();
        line.push('\n');
        // One write per line: a crash loses at most the line being written.
        log.write_all(line.as_bytes())
            .map_err(|e| anyhow!("writing the drive log: {e}"))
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
        crate::output::stderr(&format!(
            "\r\x1b[K{fps:5.1} fps  latency {:6.1} ms  {:<24}  rpm L {:6.1} R {:6.1}{}",
            stats.latency_ms,
            state_text(*state),
            cmd.left_rpm,
            cmd.right_rpm,
            motor::status_text(self.motor.telemetry()),
        ));
    }

    /// Whether a page pressed stop since the last look (its other messages are refused:
    /// `drive` takes no teleop).
    fn stop_pressed(&self) -> bool {
        self.web.as_ref().is_some_and(|v| {
            v.teleop()
                .poll()
                .contains(&web::Input::Key(crate::robot::teleop::Key::Stop))
        })
    }

    /// The frame's snapshot for the page.
    fn publish(
        &self,
        now: Instant,
        r: &trajguide_core::guide::StepReport,
        picture: web::Picture,
        stats: &Stats,
    ) {
        let Some(v) = &self.web else {
            return;
        };
        let (lin, ang) = body_speeds(r.command, &self.robot);
        let first = self.stops.len().saturating_sub(20);
        let mut status = web::Status {
            mode: "drive",
            t_s: now.seconds_since(Instant(0)),
            wall_ms: web::snapshot::wall_ms(),
            state: state_text(r.state),
            stops: self.stops[first..].to_vec(),
            v: lin,
            w: ang,
            rpm: [r.command.left_rpm, r.command.right_rpm],
            fps: stats.frame_interval_s.map_or(0.0, |dt| 1.0 / dt.max(1e-6)),
            latency_ms: stats.latency_ms,
            direction: r.direction.map(|(l, a)| [l, a]),
            ..web::Status::default()
        };
        web::robot::telemetry(&mut status, self.motor.telemetry());
        v.publish(web::Snapshot {
            picture: Some(picture),
            status,
        });
    }

    fn status_clear(&self) {
        if self.status {
            crate::output::stderr("\r\x1b[K");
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
