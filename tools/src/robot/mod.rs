//! What `drive` and `record` share on the robot: the motor controller ([`motor`]), the
//! `robot.json` settings ([`settings`]), Ctrl-C ([`interrupt`]), and keyboard
//! teleoperation for `record` ([`teleop`]).

pub mod interrupt;
pub mod motor;
pub mod settings;
pub mod strict;
pub mod teleop;

use std::path::PathBuf;

use anyhow::Result;
use trajguide_core::hal::{Drive, ErrorKind, Instant, WheelSpeeds};
use trajguide_hal_linux::camera::{self, CameraConfig, Source};
use trajguide_hal_linux::files::RawSpec;

/// The camera, the motor controller and the run's limits: the options `drive` and `record`
/// share (flattened into both subcommands).
#[derive(Clone, Debug, clap::Args)]
pub struct RobotArgs {
    /// `auto` (the D415 over V4L2, found from sysfs), /dev/videoN, or a directory of frames to
    /// replay (.png, .jpg, .yuyv, .rgb, .bgr, sorted by name).
    #[arg(long)]
    pub camera: String,
    /// A serial port (e.g. /dev/ttyACM0, the Roboteq over USB) or `none` (an emulated
    /// controller in memory: the commands are computed, nothing moves).
    #[arg(long)]
    pub motor: String,
    /// Robot config JSON (speeds, geometry, safety timings, motor wiring); missing fields keep
    /// their defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Frames per second: 6, 15 or 30 for the D415; any rate for a directory.
    #[arg(long, allow_hyphen_values = true, default_value_t = 15.0, value_parser = crate::bounds::positive(1000.0))]
    pub fps: f32,
    /// Replay the frames of a directory again after the last one.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Raw frame width in pixels (.yuyv/.rgb/.bgr files).
    #[arg(long, allow_hyphen_values = true, default_value_t = 640, value_parser = crate::bounds::count::<usize>(1, 16_384))]
    pub width: usize,
    /// Raw frame height in pixels.
    #[arg(long, allow_hyphen_values = true, default_value_t = 480, value_parser = crate::bounds::count::<usize>(1, 16_384))]
    pub height: usize,
    /// Stop after this many frames.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::count::<u64>(1, 1_000_000_000))]
    pub frames: Option<u64>,
    /// The preprocessing (must match the model's; `inspect` shows a model's).
    #[command(flatten)]
    pub preprocess: crate::pipeline::PreprocessArgs,
    /// The live view and its stop button (docs/live-view.md).
    #[command(flatten)]
    pub web: crate::web::WebArgs,
}

impl RobotArgs {
    /// The camera settings these options ask for.
    pub fn camera_config(&self) -> CameraConfig {
        let mut config = CameraConfig::default();
        config.fps = self.fps;
        config.looping = self.looping;
        config.raw = RawSpec {
            width: self.width,
            height: self.height,
            format: None,
        };
        config
    }

    /// Remembers a camera that is a file or directory of frames as an input, so that no
    /// output is written into it ([`crate::paths`]); call it before checking the outputs.
    pub fn camera_is_input(&self) {
        let path = std::path::Path::new(&self.camera);
        if path.exists() {
            crate::paths::input(path);
        }
    }

    /// Opens the camera; for a V4L2 device, prints what was opened and any note (a missing
    /// `exposure_auto_priority` control).
    pub fn open_camera(&self) -> Result<Source> {
        self.camera_is_input();
        let camera = camera::open(&self.camera, self.camera_config())?;
        if let Source::Device(d) = &camera {
            crate::output::stdout(&format!(
                "camera: {} ({}), 640x480 YUYV at {} fps, {} buffers\n",
                d.path().display(),
                d.card(),
                d.config().fps,
                d.buffers()
            ))?;
            for note in d.notes() {
                crate::output::stdout(&format!("camera: {note}\n"))?;
            }
        }
        Ok(camera)
    }

    /// The end reason once `delivered` frames reach `--frames`.
    pub fn frame_limit(&self, delivered: u64) -> Option<String> {
        let n = self.frames?;
        (delivered >= n).then(|| format!("--frames {n} reached"))
    }
}

/// A drive that only remembers the last command (`stream` and the Python `Guide` report it;
/// nothing is sent anywhere).
#[derive(Default)]
pub struct LastCommand(pub WheelSpeeds);

impl Drive for LastCommand {
    type Error = ErrorKind;

    fn set_wheels(&mut self, speeds: WheelSpeeds, _now: Instant) -> Result<(), ErrorKind> {
        self.0 = speeds;
        Ok(())
    }

    fn stop(&mut self, _now: Instant) -> Result<(), ErrorKind> {
        self.0 = WheelSpeeds::ZERO;
        Ok(())
    }
}

/// No e-stop input wired: never pressed (`drive` without one, `stream`).
pub struct NoEStop;

impl embedded_hal::digital::ErrorType for NoEStop {
    type Error = std::convert::Infallible;
}

impl embedded_hal::digital::InputPin for NoEStop {
    fn is_high(&mut self) -> Result<bool, Self::Error> {
        Ok(false)
    }

    fn is_low(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}
