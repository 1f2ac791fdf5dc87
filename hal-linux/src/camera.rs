//! Cameras: a directory of frame files delivered at a frame rate, or a V4L2 device, behind one
//! type ([`Source`], from [`open`]).
//!
//! [`FileCamera`] plays the frame files of a directory ([`files::list`]: PNG, JPEG and raw
//! `.yuyv` / `.rgb` / `.bgr` dumps, sorted by name) as the core [`Camera`]: frame `k` is due
//! `k / fps` seconds after the first poll and is stamped with that time, as a real camera stamps
//! its capture. `poll_frame` never blocks: before the next frame is due it is
//! `nb::Error::WouldBlock`; when the loop fell behind it skips to the newest due frame (as a
//! camera whose ring buffer overflowed), counting the skipped ones in [`FileCamera::dropped`].
//! Files are read when delivered, so a directory of any length costs one frame of memory.
//!
//! After the last frame the camera either starts over ([`CameraConfig::looping`]) or
//! reports [`CameraError::EndOfStream`] (kind [`ErrorKind::Disconnected`]), which the guide
//! treats as a dead camera and stops. A file that cannot be read or decoded is
//! [`CameraError::Frame`] naming it.
//!
//! [`V4l2Camera`] is the D415 colour camera (`auto`) or any `/dev/videoN` offering 640x480
//! YUYV, at 6, 15 or 30 fps; its errors are [`CameraError::V4l2`] (see [`crate::v4l2`]).
//!
//! Time: each camera has a clock on the std monotonic clock (`CLOCK_MONOTONIC`), relative to
//! its creation ([`Source::now`]), but never reads it to poll: [`Camera::poll_frame`] takes the
//! caller's `now`, as the drive's calls do, so a loop (or a test with a fake clock) uses one
//! clock for the camera, the drive and the guide. For a V4L2 camera the time passed in only
//! decides the capture timeout: frames carry the driver's capture time.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use trajguide_core::FrameError;
use trajguide_core::hal::{self, Camera, Captured, ErrorKind, Instant};

use crate::files::{self, FileError, OwnedFrame, RawSpec};
use crate::v4l2::{self, V4l2Camera, V4l2Config, V4l2Error};

/// Settings of a camera: every field applies to a [`FileCamera`] unless it says otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct CameraConfig {
    /// Frames per second: in (0, 1000] for files, 6, 15 or 30 for a V4L2 device. Default 15.
    pub fps: f32,
    /// Start over after the last frame instead of ending. Default `false`. Files only.
    pub looping: bool,
    /// Size (and optionally layout) of raw frame files. Default 640x480, layout from the
    /// extension. Ignored for PNG and JPEG. Files only.
    pub raw: RawSpec,
    /// How long without a frame is a capture timeout ([`V4l2Config::timeout`]). Default 1 s.
    /// V4L2 only.
    pub timeout: Duration,
}

/// The settings' earlier name, from when only files were cameras.
pub type FileCameraConfig = CameraConfig;

impl Default for CameraConfig {
    fn default() -> CameraConfig {
        CameraConfig {
            fps: 15.0,
            looping: false,
            raw: RawSpec {
                width: 640,
                height: 480,
                format: None,
            },
            timeout: V4l2Config::default().timeout,
        }
    }
}

impl CameraConfig {
    /// The V4L2 settings: [`V4l2Error::UnsupportedFps`] unless `fps` is 6, 15 or 30.
    pub fn v4l2(&self) -> Result<V4l2Config, V4l2Error> {
        Ok(V4l2Config {
            fps: v4l2::check_fps(self.fps)?,
            timeout: self.timeout,
            ..V4l2Config::default()
        })
    }
}

/// Why a camera could not be opened or delivered no frame.
#[derive(Debug)]
pub enum CameraError {
    /// The V4L2 camera could not be found or opened, or failed while streaming.
    V4l2(V4l2Error),
    /// The directory could not be listed.
    Open(FileError),
    /// The directory holds no frame files.
    NoFrames(PathBuf),
    /// The frame rate is not in (0, 1000].
    InvalidFps(f32),
    /// A frame file could not be read or decoded.
    Frame(FileError),
    /// A frame file was read but its size does not make a frame.
    Size(PathBuf, FrameError),
    /// Every frame was delivered and the camera does not loop.
    EndOfStream {
        /// The directory.
        dir: PathBuf,
        /// Frames delivered.
        frames: u64,
    },
}

impl fmt::Display for CameraError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CameraError::V4l2(e) => write!(f, "camera: {e}"),
            CameraError::Open(e) => write!(f, "camera: {e}"),
            CameraError::NoFrames(dir) => write!(
                f,
                "camera: {}: no frame files (.png, .jpg, .yuyv, .rgb, .bgr)",
                dir.display()
            ),
            CameraError::InvalidFps(fps) => {
                write!(f, "camera: frame rate {fps} is not in (0, 1000]")
            }
            CameraError::Frame(e) => write!(f, "camera: {e}"),
            CameraError::Size(p, e) => write!(f, "camera: {}: {e}", p.display()),
            CameraError::EndOfStream { dir, frames } => {
                write!(f, "camera: end of frames ({frames} from {})", dir.display())
            }
        }
    }
}

impl std::error::Error for CameraError {
    // No `source`: the Display already includes the inner error's text, and error chains
    // (`{:#}`) would print it twice.
}

impl From<V4l2Error> for CameraError {
    fn from(e: V4l2Error) -> CameraError {
        CameraError::V4l2(e)
    }
}

impl hal::Error for CameraError {
    fn kind(&self) -> ErrorKind {
        match self {
            CameraError::V4l2(e) => hal::Error::kind(e),
            CameraError::EndOfStream { .. } | CameraError::Open(_) | CameraError::NoFrames(_) => {
                ErrorKind::Disconnected
            }
            CameraError::Frame(_) | CameraError::Size(..) => ErrorKind::Protocol,
            CameraError::InvalidFps(_) => ErrorKind::Other,
        }
    }
}

/// Opens the camera named by `spec`:
/// - `auto`: the D415's colour camera, found from sysfs ([`V4l2Camera::open_d415`]);
/// - a path under `/dev/` (`/dev/video4`, `/dev/v4l/by-id/...`) or any character device: that
///   V4L2 device ([`V4l2Camera::open`]);
/// - anything else: a directory of frame files ([`FileCamera::open`]).
///
/// For a device, `config.fps` must be 6, 15 or 30 ([`V4l2Error::UnsupportedFps`], checked before
/// the device is touched).
pub fn open(spec: &str, config: CameraConfig) -> Result<Source, CameraError> {
    use std::os::unix::fs::FileTypeExt;
    let path = Path::new(spec);
    let is_device = spec.starts_with("/dev/")
        || std::fs::metadata(path).is_ok_and(|m| m.file_type().is_char_device());
    if spec == "auto" {
        Ok(Source::Device(V4l2Camera::open_d415(config.v4l2()?)?))
    } else if is_device {
        Ok(Source::Device(V4l2Camera::open(path, config.v4l2()?)?))
    } else {
        FileCamera::open(path, config).map(Source::Files)
    }
}

/// Either camera, as the drive loop uses them: what [`open`] returns.
#[derive(Debug)]
pub enum Source {
    /// A directory of frame files.
    Files(FileCamera),
    /// A V4L2 device.
    Device(V4l2Camera),
}

impl Source {
    /// Now on the camera's clock: time since it was opened.
    pub fn now(&self) -> Instant {
        match self {
            Source::Files(c) => c.now(),
            Source::Device(c) => c.now(),
        }
    }

    /// Frames delivered so far.
    pub fn delivered(&self) -> u64 {
        match self {
            Source::Files(c) => c.delivered(),
            Source::Device(c) => c.delivered(),
        }
    }

    /// Frames skipped (the caller polled too late for them) or, for a device, lost.
    pub fn dropped(&self) -> u64 {
        match self {
            Source::Files(c) => c.dropped(),
            Source::Device(c) => c.dropped(),
        }
    }

    /// The capture time of the last frame delivered.
    pub fn last_timestamp(&self) -> Option<Instant> {
        match self {
            Source::Files(c) => c.last_timestamp(),
            Source::Device(c) => c.last_timestamp(),
        }
    }

    /// The text of the last error returned (the guide only keeps its kind).
    pub fn last_error(&self) -> Option<&str> {
        match self {
            Source::Files(c) => c.last_error(),
            Source::Device(c) => c.last_error(),
        }
    }

    /// Whether the end of the frame files has been reported; never for a device.
    pub fn ended(&self) -> bool {
        match self {
            Source::Files(c) => c.ended(),
            Source::Device(_) => false,
        }
    }

    /// When the next frame file is due; `None` before the first poll and for a device (its
    /// frames come when the camera captures them).
    pub fn next_due(&self) -> Option<Instant> {
        match self {
            Source::Files(c) => c.next_due(),
            Source::Device(_) => None,
        }
    }

    /// Sleeps until the next frame is due (files) or ready (a device, by `poll(2)`), but at
    /// most `max`: what a loop does between two steps so that it neither spins nor adds
    /// latency.
    pub fn wait(&self, max: Duration) {
        match self {
            Source::Files(c) => {
                let wait = c.next_due().map_or(Duration::ZERO, |due| {
                    Duration::from_micros(due.0.saturating_sub(c.now().0))
                });
                std::thread::sleep(wait.min(max));
            }
            Source::Device(d) => d.wait(max),
        }
    }
}

impl Camera for Source {
    type Error = CameraError;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, CameraError> {
        match self {
            Source::Files(c) => c.poll_frame(now),
            Source::Device(c) => c.poll_frame(now).map_err(|e| e.map(CameraError::V4l2)),
        }
    }
}

/// A directory of frame files as a camera (see the module docs).
#[derive(Debug)]
pub struct FileCamera {
    dir: PathBuf,
    files: Vec<PathBuf>,
    config: CameraConfig,
    origin: std::time::Instant,
    /// Time of the first poll: frame `k` is due at `start + k / fps`.
    start: Option<Instant>,
    /// Index of the next frame to deliver (counting across loops).
    next: u64,
    delivered: u64,
    dropped: u64,
    frame: Option<OwnedFrame>,
    last_timestamp: Option<Instant>,
    last_error: Option<String>,
    ended: bool,
}

impl FileCamera {
    /// A camera playing the frame files of `dir`, sorted by name.
    pub fn open(dir: &Path, config: CameraConfig) -> Result<FileCamera, CameraError> {
        if !(config.fps.is_finite() && config.fps > 0.0 && config.fps <= 1000.0) {
            return Err(CameraError::InvalidFps(config.fps));
        }
        let files = files::list(dir).map_err(CameraError::Open)?;
        if files.is_empty() {
            return Err(CameraError::NoFrames(dir.to_owned()));
        }
        Ok(FileCamera {
            dir: dir.to_owned(),
            files,
            config,
            origin: std::time::Instant::now(),
            start: None,
            next: 0,
            delivered: 0,
            dropped: 0,
            frame: None,
            last_timestamp: None,
            last_error: None,
            ended: false,
        })
    }

    /// The frame files, in playing order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Now on the camera's std clock: time since it was opened.
    pub fn now(&self) -> Instant {
        Instant(u64::try_from(self.origin.elapsed().as_micros()).unwrap_or(u64::MAX))
    }

    /// Frames delivered so far.
    pub fn delivered(&self) -> u64 {
        self.delivered
    }

    /// Frames skipped because the caller polled too late for them.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The capture time of the last frame delivered.
    pub fn last_timestamp(&self) -> Option<Instant> {
        self.last_timestamp
    }

    /// The text of the last error returned (the guide only keeps its kind).
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// Whether the end of the stream has been reported ([`CameraError::EndOfStream`]).
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// When the next frame (or the end of the stream) is due; `None` before the first poll.
    pub fn next_due(&self) -> Option<Instant> {
        self.start.map(|s| self.due(s, self.next))
    }

    fn due(&self, start: Instant, k: u64) -> Instant {
        Instant(start.0 + (k as f64 * 1e6 / f64::from(self.config.fps)).ceil() as u64)
    }
}

/// Polls at `now`: frame `k` is due `k / fps` seconds after the first poll's `now`, so any
/// clock that never goes back will do; the drive loop passes [`FileCamera::now`].
impl Camera for FileCamera {
    type Error = CameraError;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, CameraError> {
        let start = *self.start.get_or_insert(now);
        if now < self.due(start, self.next) {
            return Err(nb::Error::WouldBlock);
        }
        // The newest frame due by `now` (the `due` rounding makes `k >= self.next`).
        let elapsed = now.0.saturating_sub(start.0) as f64;
        let newest = ((elapsed * f64::from(self.config.fps) / 1e6).floor() as u64).max(self.next);
        let n = self.files.len() as u64;
        let k = if self.config.looping {
            newest
        } else if self.next < n {
            newest.min(n - 1)
        } else {
            let e = CameraError::EndOfStream {
                dir: self.dir.clone(),
                frames: self.delivered,
            };
            self.last_error = Some(e.to_string());
            self.ended = true;
            return Err(nb::Error::Other(e));
        };
        self.dropped += k - self.next;
        self.next = k + 1;
        let timestamp = self.due(start, k);
        let path = &self.files[(k % n) as usize];
        let loaded = files::load(path, Some(self.config.raw)).map_err(CameraError::Frame);
        let frame = match loaded {
            Ok(f) => self.frame.insert(f),
            Err(e) => {
                self.last_error = Some(e.to_string());
                return Err(nb::Error::Other(e));
            }
        };
        match frame.frame() {
            Ok(frame) => {
                self.delivered += 1;
                self.last_timestamp = Some(timestamp);
                Ok(Captured { frame, timestamp })
            }
            Err(e) => {
                let e = CameraError::Size(path.clone(), e);
                self.last_error = Some(e.to_string());
                Err(nb::Error::Other(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajguide_core::PixelFormat;
    use trajguide_core::hal::Error as _;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tg-camera-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Three 2x1 YUYV frames whose first byte (luma) is 10, 20, 30, named out of order.
    fn yuyv_dir(name: &str) -> PathBuf {
        let dir = temp_dir(name);
        for (file, y) in [("b.yuyv", 20u8), ("a.yuyv", 10), ("c.yuyv", 30)] {
            std::fs::write(dir.join(file), [y, 128, y, 128]).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), b"not a frame").unwrap();
        dir
    }

    fn config(fps: f32, looping: bool) -> CameraConfig {
        CameraConfig {
            fps,
            looping,
            raw: RawSpec {
                width: 2,
                height: 1,
                format: None,
            },
            ..CameraConfig::default()
        }
    }

    fn ms(t: u64) -> Instant {
        Instant::from_millis(t)
    }

    /// The first byte and the timestamp of the frame delivered at `t` ms, or the error.
    fn poll(cam: &mut FileCamera, t: u64) -> nb::Result<(u8, Instant), CameraError> {
        cam.poll_frame(ms(t))
            .map(|c| (c.frame.row(0).map_or(0, |r| r[0]), c.timestamp))
    }

    #[test]
    fn frames_come_in_name_order_at_the_frame_rate_then_end() {
        let dir = yuyv_dir("order");
        let mut cam = FileCamera::open(&dir, config(10.0, false)).unwrap();
        assert_eq!(cam.files().len(), 3);
        assert_eq!(poll(&mut cam, 1000).unwrap(), (10, ms(1000)));
        assert!(matches!(poll(&mut cam, 1050), Err(nb::Error::WouldBlock)));
        assert_eq!(cam.next_due(), Some(ms(1100)));
        assert_eq!(poll(&mut cam, 1100).unwrap(), (20, ms(1100)));
        // Late by more than a period: the newest due frame, stamped when it was due.
        assert_eq!(poll(&mut cam, 1290).unwrap(), (30, ms(1200)));
        assert!(matches!(poll(&mut cam, 1299), Err(nb::Error::WouldBlock)));
        match poll(&mut cam, 1300) {
            Err(nb::Error::Other(e @ CameraError::EndOfStream { frames: 3, .. })) => {
                assert_eq!(e.kind(), ErrorKind::Disconnected);
                assert!(cam.last_error().unwrap().contains("end of frames"));
            }
            other => panic!("expected the end of the stream, got {other:?}"),
        }
        assert!(cam.ended());
        assert!(matches!(poll(&mut cam, 5000), Err(nb::Error::Other(_))));
        assert_eq!((cam.delivered(), cam.dropped()), (3, 0));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_late_poll_skips_to_the_newest_frame_and_looping_starts_over() {
        let dir = yuyv_dir("loop");
        let mut cam = FileCamera::open(&dir, config(10.0, true)).unwrap();
        assert_eq!(poll(&mut cam, 0).unwrap().0, 10);
        // Frames 1 and 2 are skipped; frame 3 is the first file again.
        assert_eq!(poll(&mut cam, 320).unwrap(), (10, ms(300)));
        assert_eq!(poll(&mut cam, 400).unwrap().0, 20);
        assert_eq!((cam.delivered(), cam.dropped()), (3, 2));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_std_clock_delivers_the_first_frame_at_once() {
        let dir = temp_dir("png");
        image::RgbImage::from_pixel(4, 2, image::Rgb([200, 10, 30]))
            .save(dir.join("f.png"))
            .unwrap();
        let mut cam = FileCamera::open(&dir, FileCameraConfig::default()).unwrap();
        let now = cam.now();
        let c = cam.poll_frame(now).unwrap();
        assert_eq!(
            (c.frame.width(), c.frame.height(), c.frame.format()),
            (4, 2, PixelFormat::Rgb888)
        );
        assert_eq!(&c.frame.row(0).unwrap()[..3], &[200, 10, 30]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_inputs_are_typed_errors_naming_what_was_wrong() {
        let missing = std::env::temp_dir().join("tg-camera-no-such-dir");
        let e = FileCamera::open(&missing, FileCameraConfig::default()).unwrap_err();
        assert!(matches!(e, CameraError::Open(_)));
        assert!(e.to_string().contains("tg-camera-no-such-dir"));

        let dir = temp_dir("bad");
        assert!(matches!(
            FileCamera::open(&dir, FileCameraConfig::default()),
            Err(CameraError::NoFrames(_))
        ));
        assert!(matches!(
            FileCamera::open(&dir, config(0.0, false)),
            Err(CameraError::InvalidFps(_))
        ));
        // A raw file of the wrong size, and a "PNG" that is not one.
        std::fs::write(dir.join("a.yuyv"), [1u8, 2, 3]).unwrap();
        std::fs::write(dir.join("b.png"), b"not a png").unwrap();
        let mut cam = FileCamera::open(&dir, config(10.0, false)).unwrap();
        for (t, name) in [(0, "a.yuyv"), (100, "b.png")] {
            match poll(&mut cam, t) {
                Err(nb::Error::Other(e @ CameraError::Frame(_))) => {
                    assert_eq!(e.kind(), ErrorKind::Protocol);
                    assert!(e.to_string().contains(name), "{e}");
                }
                other => panic!("expected a frame error for {name}, got {other:?}"),
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
