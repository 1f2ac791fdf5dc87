//! `trajguide record`: drive the robot by hand and record a dataset (`docs/dataset.md`).
//!
//! Each camera frame goes through the same preprocessing as `drive` (blur, HSV, the colour
//! tree, the 32x32 grid); the row written is the grid, the teleoperated command at that
//! moment as a direction of unit length (`linear`, `angular` = (v / v_max, w / w_max),
//! normalised; (0, 0) while stopped, which training skips), the frame's capture time `t` in
//! seconds since the recording began, and `bad`: 0, or 1 once the `b` key marked the row as
//! belonging to the last `--bad-seconds` (a soft delete: the row stays, training skips it).
//!
//! Crash safety: rows go to `RUN.csv.part`, which is flushed and synced at least once a second,
//! so a crash (or a pulled battery) loses at most the last second; the `bad` flags of earlier
//! rows are rewritten in place (one byte each). A clean end (`q`, Ctrl-C, end of the frames,
//! `--frames`) renames the file to `RUN.csv`, and so does a camera or motor fault, after the
//! motors are stopped (the rows are whole; the error says how many were kept). An existing
//! `RUN.csv` or `RUN.csv.part` is never overwritten.
//!
//! The motor is driven as in `drive` (the same controller setup and watchdog); the command is
//! sent at least every 50 ms, so the controller's watchdog only trips when the loop stalls.
//! Any camera or motor fault ends the recording with the motors stopped, keeping the rows.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use trajguide_core::control::RobotConfig;
use trajguide_core::control::law::wheel_targets;
use trajguide_core::hal::{Camera as _, Drive as _, Instant};
use trajguide_core::{Preprocessor, TreeSet};
use trajguide_hal_linux::camera::Source;

use crate::robot::interrupt::{INTERRUPTED, Interrupt};
use crate::robot::motor::Motor;
use crate::robot::teleop::{Command, Key, Teleop};
use crate::robot::{RobotArgs, settings};
use crate::web::{self, Input, Viewer};

/// Longest time between two wheel commands (keeps the controller's watchdog fed).
const COMMAND_EVERY: Duration = Duration::from_millis(50);
/// Longest time rows stay in memory before they are flushed and synced.
const SYNC_EVERY_S: f32 = 1.0;
/// Longest wait for a frame between two looks at the keyboard.
const IDLE: Duration = Duration::from_millis(20);
/// Size of one row's write buffer: a second of 30 fps rows fits.
const BUFFER: usize = 128 * 1024;

/// Options of `trajguide record`.
#[derive(clap::Args, Clone, Debug)]
pub struct RecordOptions {
    /// Camera, motor, robot.json, frame rate and limits.
    #[command(flatten)]
    pub robot: RobotArgs,
    /// `keyboard` (the terminal, raw mode), `script:FILE` (timed keys, one `SECONDS KEY`
    /// per line) or `web` (only the page of --web, which steers with any of them).
    #[arg(long, default_value = "keyboard")]
    pub teleop: String,
    /// The dataset CSV to write (written as OUTPUT.part, renamed at the end).
    #[arg(long)]
    pub output: PathBuf,
    /// Colour tree JSON; default the shipped yellow-tape tree.
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// How far back the `b` key marks rows bad, seconds.
    #[arg(long, allow_hyphen_values = true, default_value_t = 3.0, value_parser = crate::bounds::positive(60.0))]
    pub bad_seconds: f32,
}

/// Runs the command; returns the summary.
pub fn run(o: &RecordOptions) -> Result<String> {
    // --bad-seconds is bounded as the command line is parsed (docs/cli.md).
    o.robot.preprocess.config()?;
    let (robot, motor_settings) = settings::read(o.robot.config.as_deref())?;
    let trees = match &o.tree {
        Some(p) => crate::assets::read_tree(p)?,
        None => crate::assets::default_tree("yellow")?,
    };
    let part = part_path(&o.output)?;
    o.robot.camera_is_input();
    crate::paths::output(&o.output)?;
    crate::pipeline::Recorded::check_beside(&o.output)?;
    for p in [
        &o.output,
        &part,
        &crate::pipeline::Recorded::beside(&o.output),
    ] {
        if p.exists() {
            bail!(
                "{} exists; record to another name (nothing was overwritten)",
                p.display()
            );
        }
    }
    if o.teleop == "web" && o.robot.web.web.is_none() {
        bail!("--teleop web is the page's: give --web too");
    }
    let camera = o.robot.open_camera()?;
    let motor = Motor::open(&o.robot.motor, false, &motor_settings)?;
    let interrupt = Interrupt::install()?;
    let teleop = Teleop::open(&o.teleop)?;
    let tree = trees.trees().first().context("the tree set is empty")?;
    let tree_name = tree.name().to_owned();
    let web = web::robot::start(&o.robot.web, o.robot.preprocess.config()?, tree, true)?;
    let writer = Rows::create(&part, o.bad_seconds)?;
    let mut rec = Recorder {
        o,
        robot,
        trees,
        camera,
        motor,
        teleop,
        interrupt,
        writer,
        web,
    };
    let ended = rec.record();
    // Whatever happened, the motors stop and the rows are kept.
    let camera = &rec.camera;
    let stopped = rec.motor.stop_and_settle(&|| camera.now());
    let kept = rec.writer.finish();
    drop(rec.teleop);
    let (rows, bad) = match kept {
        Ok((0, _)) => {
            // A header alone is no dataset: nothing is left behind.
            let _ = std::fs::remove_file(&part);
            ended?;
            stopped.map_err(|e| anyhow::anyhow!("stopping the motors: {e}"))?;
            bail!(
                "no frames were recorded; {} was not written",
                o.output.display()
            );
        }
        Ok(k) => k,
        Err(e) => return Err(e),
    };
    // Every row written is whole and synced: keep them under the real name even after a
    // fault, and then report the fault.
    std::fs::rename(&part, &o.output)
        .with_context(|| format!("cannot rename {} to {}", part.display(), o.output.display()))?;
    sync_dir(&o.output)?;
    let record = crate::pipeline::Recorded::of(&o.robot.preprocess.config()?, &tree_name);
    let sidecar = record.write_beside(&o.output)?;
    let summary = format!(
        "recorded {rows} frames ({bad} marked bad) to {} (+ {})",
        o.output.display(),
        sidecar.display()
    );
    match (ended, stopped) {
        (Ok(reason), Ok(())) => Ok(format!("{summary}; stopped: {reason}\n")),
        (Ok(reason), Err(stop)) => {
            bail!("stopped ({reason}), but stopping the motors failed: {stop} ({summary})")
        }
        (Err(e), Ok(())) => bail!("{e} ({summary})"),
        (Err(e), Err(stop)) => {
            bail!("{e}; stopping the motors failed too: {stop} ({summary})")
        }
    }
}

/// `RUN.csv` → `RUN.csv.part`.
fn part_path(output: &Path) -> Result<PathBuf> {
    let name = output
        .file_name()
        .with_context(|| format!("{}: not a file path", output.display()))?;
    Ok(output.with_file_name(format!("{}.part", name.to_string_lossy())))
}

struct Recorder<'a> {
    o: &'a RecordOptions,
    robot: RobotConfig,
    trees: TreeSet,
    camera: Source,
    motor: Motor,
    teleop: Teleop,
    interrupt: Interrupt,
    writer: Rows,
    /// The live view (`--web`): a second source of keys, with the joystick, the gamepad,
    /// the recording switch and the deadman (`crate::web::teleop`).
    web: Option<Viewer>,
}

impl Recorder<'_> {
    /// Records until the end; the reason it ended, or the fault.
    fn record(&mut self) -> Result<String> {
        let camera = &self.camera;
        self.motor
            .setup(&|| camera.now())
            .map_err(|e| anyhow!("motor setup on {}: {e}", self.motor.name()))?;
        let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
        let config = self.o.robot.preprocess.config()?;
        let mut command = Command::default();
        let mut recording = true;
        // When the command last changed, for the page (`web::Status::command_ms`).
        let mut command_ms = 0;
        let mut rate = web::robot::Rate::default();
        let mut last_sent: Option<Instant> = None;
        let nl = self.teleop.newline();
        let start = self.camera.now();
        self.say(&format!(
            "recording to {} (arrows or wasd steer, space stops, b marks the last {} s bad, \
             q ends){nl}",
            self.writer.path.display(),
            self.o.bad_seconds
        ));
        loop {
            if self.interrupt.raised() {
                return Ok(INTERRUPTED.into());
            }
            let now = self.camera.now();
            let seconds = now.seconds_since(start);
            let mut changed = false;
            let mut inputs: Vec<Input> = self
                .teleop
                .poll(seconds)?
                .into_iter()
                .map(Input::Key)
                .collect();
            if let Some(v) = &self.web {
                inputs.extend(v.teleop().poll());
            }
            for input in inputs {
                let key = match input {
                    Input::Key(k) => k,
                    Input::Set(c) => {
                        changed |= c != command;
                        command = c;
                        continue;
                    }
                    Input::Record(on) => {
                        if on != recording {
                            recording = on;
                            let word = if on { "resumed" } else { "paused" };
                            self.say(&format!("{seconds:.3} s recording {word}{nl}"));
                        }
                        continue;
                    }
                };
                match key {
                    Key::Quit => return Ok("quit key".into()),
                    Key::Bad => {
                        let n = self.writer.mark_bad(seconds - self.o.bad_seconds)?;
                        self.say(&format!("{seconds:.3} s marked {n} rows bad{nl}"));
                    }
                    k => {
                        command.apply(k);
                        changed = true;
                    }
                }
            }
            self.motor.tick(now);
            if self.motor.needs_setup() {
                let camera = &self.camera;
                self.motor.setup(&|| camera.now()).map_err(|e| {
                    anyhow!(
                        "stopped on a motor fault: the port was reopened, and setup failed: {e}"
                    )
                })?;
            }
            if changed
                || last_sent.is_none_or(|t| now.seconds_since(t) >= COMMAND_EVERY.as_secs_f32())
            {
                let wheels = wheel_targets(command.linear, command.angular, &self.robot);
                self.motor
                    .set_wheels(wheels, now)
                    .map_err(|e| anyhow!("stopped on a motor fault: {e}"))?;
                last_sent = Some(now);
                if changed {
                    command_ms = web::snapshot::wall_ms();
                    self.say(&format!(
                        "{seconds:.3} s command: linear {:+.1}, angular {:+.1} (rpm L {:.0} R {:.0}){nl}",
                        command.linear, command.angular, wheels.left_rpm, wheels.right_rpm
                    ));
                }
            }
            match self.camera.poll_frame(now) {
                Ok(captured) => {
                    let ts = captured.timestamp;
                    let t = ts.seconds_since(start);
                    rate.frame(ts);
                    let picture = web::robot::watched(self.web.as_ref())
                        .then(|| web::robot::picture(&captured.frame));
                    if recording
                        && let Ok(out) =
                            pre.process(&captured.frame, &self.trees.trees()[..1], &config)
                        && let Some(grid) = out.grid(0)
                    {
                        let (l, a) = command.unit();
                        self.writer.push(grid, l, a, t)?;
                    }
                    if let Some(v) = self.web.as_ref().filter(|_| picture.is_some()) {
                        let wheels = wheel_targets(command.linear, command.angular, &self.robot);
                        let (lin, ang) = web::sim::twist(wheels, &self.robot);
                        let mut status = web::Status {
                            mode: "record",
                            t_s: seconds,
                            wall_ms: web::snapshot::wall_ms(),
                            command_ms,
                            state: if recording { "recording" } else { "paused" }.into(),
                            v: lin,
                            w: ang,
                            rpm: [wheels.left_rpm, wheels.right_rpm],
                            fps: rate.fps(),
                            latency_ms: self.camera.now().seconds_since(ts) * 1e3,
                            direction: Some([command.linear, command.angular]),
                            recording: Some(recording),
                            teleop: true,
                            ..web::Status::default()
                        };
                        web::robot::telemetry(&mut status, self.motor.telemetry());
                        v.publish(web::Snapshot { picture, status });
                    }
                }
                Err(nb::Error::WouldBlock) => {}
                Err(nb::Error::Other(e)) => {
                    if self.camera.ended() {
                        return Ok(e.to_string());
                    }
                    bail!("stopped on a camera fault: {e}");
                }
            }
            // `?FF` among them: a controller fault ends the recording at the next command.
            self.motor.poll_status(now);
            // Bad replies the driver survived, each told once (as `drive` does).
            for notice in self.motor.take_notices() {
                self.say(&format!("{seconds:.3} s {notice}{nl}"));
            }
            self.writer.sync_if_due(seconds)?;
            if let Some(end) = self.o.robot.frame_limit(self.camera.delivered()) {
                return Ok(end);
            }
            self.camera.wait(IDLE);
        }
    }

    /// A live line; a closed stdout must not end a recording, so its error is dropped.
    fn say(&self, text: &str) {
        let _ = crate::output::stdout(text);
    }
}

/// The dataset file being written.
struct Rows {
    path: PathBuf,
    out: BufWriter<File>,
    /// Bytes written so far (buffered or not).
    len: u64,
    /// `(t, offset of its bad flag)` of the rows that a `b` key may still mark.
    recent: std::collections::VecDeque<(f32, u64)>,
    /// How far back a `b` key reaches, seconds.
    window: f32,
    rows: u64,
    bad: u64,
    last_sync: f32,
}

impl Rows {
    fn create(path: &Path, window: f32) -> Result<Rows> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        sync_dir(path)?;
        let mut header = (0..1024)
            .map(|i| format!("p{i}"))
            .collect::<Vec<_>>()
            .join(",");
        header.push_str(",linear,angular,t,bad\n");
        let mut rows = Rows {
            path: path.to_owned(),
            out: BufWriter::with_capacity(BUFFER, file),
            len: 0,
            recent: Default::default(),
            window,
            rows: 0,
            bad: 0,
            last_sync: 0.0,
        };
        if let Err(e) = rows.write(header.as_bytes()).and_then(|()| rows.sync()) {
            // A full disk must not leave an empty `.part` that blocks the next run.
            let _ = std::fs::remove_file(path);
            return Err(e);
        }
        Ok(rows)
    }

    fn write(&mut self, bytes: &[u8]) -> Result<()> {
        self.out
            .write_all(bytes)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.len += bytes.len() as u64;
        Ok(())
    }

    fn push(&mut self, grid: &trajguide_core::Grid, l: f32, a: f32, t: f32) -> Result<()> {
        let mut row = String::with_capacity(2 * 1024 + 40);
        for bit in grid.iter() {
            row.push(if bit { '1' } else { '0' });
            row.push(',');
        }
        row.push_str(&format!("{l},{a},{t:.4},0\n"));
        // The flag is the byte before the newline.
        let flag = self.len + row.len() as u64 - 2;
        self.write(row.as_bytes())?;
        while self
            .recent
            .front()
            .is_some_and(|&(old, _)| old < t - self.window)
        {
            self.recent.pop_front();
        }
        self.recent.push_back((t, flag));
        self.rows += 1;
        Ok(())
    }

    /// Marks the rows captured at or after `since` (seconds) bad; how many were newly marked.
    fn mark_bad(&mut self, since: f32) -> Result<usize> {
        self.out
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))?;
        let file = self.out.get_ref();
        let mut n = 0;
        while let Some(&(t, flag)) = self.recent.back() {
            if t < since {
                break;
            }
            file.write_all_at(b"1", flag)
                .with_context(|| format!("writing {}", self.path.display()))?;
            self.recent.pop_back();
            n += 1;
        }
        // Rows before `since` can no longer be reached by a later key (it reaches back as far).
        self.recent.clear();
        self.bad += n as u64;
        Ok(n)
    }

    fn sync_if_due(&mut self, seconds: f32) -> Result<()> {
        if seconds - self.last_sync >= SYNC_EVERY_S {
            self.sync()?;
            self.last_sync = seconds;
        }
        Ok(())
    }

    fn sync(&mut self) -> Result<()> {
        self.out
            .flush()
            .and_then(|()| self.out.get_ref().sync_data())
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Flushes and syncs; `(rows, rows marked bad)`.
    fn finish(&mut self) -> Result<(u64, u64)> {
        self.sync()?;
        Ok((self.rows, self.bad))
    }
}

/// Syncs the directory holding `path`, so a new or renamed entry survives a power cut.
fn sync_dir(path: &Path) -> Result<()> {
    let dir = crate::atomic::parent_dir(path);
    File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("cannot sync {}", dir.display()))
}
