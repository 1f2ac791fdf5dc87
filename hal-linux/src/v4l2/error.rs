//! What can go wrong finding, opening or reading the camera; each error names the device.

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rustix::io::Errno;
use trajguide_core::FrameError;
use trajguide_core::hal::{self, ErrorKind};

use super::sys;
use super::sysfs::{self, VideoNode};

/// Why a V4L2 camera could not be found, opened or deliver a frame. Each names the device (or
/// the sysfs directory) and what was wrong with it.
#[derive(Debug)]
#[non_exhaustive]
pub enum V4l2Error {
    /// sysfs lists no video device at all (`dir` is `<sysfs>/class/video4linux`).
    NoVideoDevices {
        /// The directory looked in.
        dir: PathBuf,
    },
    /// sysfs could not be read.
    Sysfs {
        /// What could not be read.
        path: PathBuf,
        /// Why.
        error: io::Error,
    },
    /// There are video devices, but none is a D415's colour node.
    NoD415 {
        /// The video nodes that are there.
        found: Vec<VideoNode>,
    },
    /// The D415's colour interface has nodes, but none is a usable capture device; one error per
    /// node tried, lowest number first.
    D415Unusable {
        /// Why each node was passed over.
        tried: Vec<V4l2Error>,
    },
    /// The frame rate is not one of [`FRAME_RATES`](super::FRAME_RATES) (checked before touching the device).
    UnsupportedFps(f32),
    /// The device file does not exist.
    Missing(PathBuf),
    /// The device file exists but could not be opened (permissions, busy).
    Open {
        /// The device.
        path: PathBuf,
        /// Why.
        error: io::Error,
    },
    /// The file is not a V4L2 device (not a character device, or it refuses `VIDIOC_QUERYCAP`).
    NotV4l2 {
        /// The file.
        path: PathBuf,
        /// What it is instead.
        why: String,
    },
    /// A V4L2 device, but not one that streams video frames (e.g. a metadata node).
    NotCapture {
        /// The device.
        path: PathBuf,
        /// Its name.
        card: String,
        /// Its `V4L2_CAP_*` device capabilities.
        caps: u32,
    },
    /// A capture device that does not offer YUYV at 640x480.
    NoYuyv640x480 {
        /// The device.
        path: PathBuf,
        /// Its name.
        card: String,
    },
    /// The driver answered the 640x480 YUYV request with another format.
    FormatRefused {
        /// The device.
        path: PathBuf,
        /// The width it chose.
        width: u32,
        /// The height it chose.
        height: u32,
        /// The pixel format it chose (four-character code).
        fourcc: u32,
    },
    /// The driver did not take the frame interval `1/fps`.
    FrameRateRefused {
        /// The device.
        path: PathBuf,
        /// The frame rate asked for.
        fps: u32,
        /// The interval it chose (seconds as numerator / denominator); `None` if it cannot set
        /// one at all.
        got: Option<(u32, u32)>,
    },
    /// An ioctl failed.
    Ioctl {
        /// The device.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The error.
        error: io::Error,
    },
    /// A buffer could not be viewed as a frame.
    Frame {
        /// The device.
        path: PathBuf,
        /// Why.
        error: FrameError,
    },
    /// No frame arrived for the configured timeout.
    Timeout {
        /// The device.
        path: PathBuf,
        /// How long it has been without a frame.
        waited: Duration,
    },
    /// The device went away (`ENODEV`: unplugged).
    Disconnected {
        /// The device.
        path: PathBuf,
    },
}

/// A four-character code as text (`YUYV`), or in hex if it is not printable.
pub fn fourcc_text(code: u32) -> String {
    let bytes = code.to_le_bytes();
    if bytes.iter().all(|b| b.is_ascii_graphic() || *b == b' ') {
        String::from_utf8_lossy(&bytes).into_owned()
    } else {
        format!("{code:#010x}")
    }
}

impl fmt::Display for V4l2Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            V4l2Error::NoVideoDevices { dir } => write!(
                f,
                "no video devices ({} is empty or missing): is the D415 plugged in?",
                dir.display()
            ),
            V4l2Error::Sysfs { path, error } => write!(f, "{}: {error}", path.display()),
            V4l2Error::NoD415 { found } => {
                write!(
                    f,
                    "no RealSense D415 colour camera (USB {:04x}:{:04x}, interface {}) among the \
                     video devices: ",
                    sysfs::INTEL_VENDOR,
                    sysfs::D415_PRODUCT,
                    sysfs::D415_COLOUR_INTERFACE
                )?;
                for (i, node) in found.iter().enumerate() {
                    write!(f, "{}{node}", if i == 0 { "" } else { "; " })?;
                }
                f.write_str(" (give /dev/videoN to use another camera)")
            }
            V4l2Error::D415Unusable { tried } => {
                f.write_str("the D415 colour interface has no usable capture node: ")?;
                for (i, e) in tried.iter().enumerate() {
                    write!(f, "{}{e}", if i == 0 { "" } else { "; " })?;
                }
                Ok(())
            }
            V4l2Error::UnsupportedFps(fps) => write!(
                f,
                "frame rate {fps} is not one the D415 colour camera offers at 640x480 YUYV \
                 (6, 15 or 30)"
            ),
            V4l2Error::Missing(path) => write!(
                f,
                "{}: no such device (is the camera plugged in? `auto` finds a D415)",
                path.display()
            ),
            V4l2Error::Open { path, error } => {
                write!(f, "{}: cannot open: {error}", path.display())
            }
            V4l2Error::NotV4l2 { path, why } => {
                write!(f, "{}: not a V4L2 device ({why})", path.display())
            }
            V4l2Error::NotCapture { path, card, caps } => write!(
                f,
                "{}: {card:?} is a V4L2 device but not a streaming video capture device \
                 (capabilities {caps:#010x}{})",
                path.display(),
                if caps & sys::CAP_META_CAPTURE != 0 {
                    ": a metadata node"
                } else {
                    ""
                }
            ),
            V4l2Error::NoYuyv640x480 { path, card } => write!(
                f,
                "{}: {card:?} does not offer YUYV frames at 640x480",
                path.display()
            ),
            V4l2Error::FormatRefused {
                path,
                width,
                height,
                fourcc,
            } => write!(
                f,
                "{}: asked for 640x480 YUYV, the driver set {width}x{height} {}",
                path.display(),
                fourcc_text(*fourcc)
            ),
            V4l2Error::FrameRateRefused { path, fps, got } => match got {
                Some((n, d)) => write!(
                    f,
                    "{}: asked for {fps} fps, the driver set {n}/{d} s per frame",
                    path.display()
                ),
                None => write!(
                    f,
                    "{}: asked for {fps} fps, the driver cannot set a frame rate",
                    path.display()
                ),
            },
            V4l2Error::Ioctl { path, op, error } => {
                write!(f, "{}: cannot {op}: {error}", path.display())
            }
            V4l2Error::Frame { path, error } => write!(f, "{}: {error}", path.display()),
            V4l2Error::Timeout { path, waited } => write!(
                f,
                "{}: no frame for {} ms (capture timeout)",
                path.display(),
                waited.as_millis()
            ),
            V4l2Error::Disconnected { path } => {
                write!(f, "{}: device disconnected", path.display())
            }
        }
    }
}

impl std::error::Error for V4l2Error {}

impl hal::Error for V4l2Error {
    fn kind(&self) -> ErrorKind {
        match self {
            V4l2Error::Timeout { .. } => ErrorKind::Timeout,
            V4l2Error::Disconnected { .. }
            | V4l2Error::Missing(_)
            | V4l2Error::NoVideoDevices { .. }
            | V4l2Error::NoD415 { .. }
            | V4l2Error::D415Unusable { .. } => ErrorKind::Disconnected,
            V4l2Error::Frame { .. } => ErrorKind::Protocol,
            V4l2Error::Sysfs { .. }
            | V4l2Error::UnsupportedFps(_)
            | V4l2Error::Open { .. }
            | V4l2Error::NotV4l2 { .. }
            | V4l2Error::NotCapture { .. }
            | V4l2Error::NoYuyv640x480 { .. }
            | V4l2Error::FormatRefused { .. }
            | V4l2Error::FrameRateRefused { .. }
            | V4l2Error::Ioctl { .. } => ErrorKind::Other,
        }
    }
}

/// A failed ioctl as an error; `ENODEV`, and `EIO` (what videobuf2 answers once the device
/// is gone), are [`V4l2Error::Disconnected`].
pub(super) fn ioctl_error(path: &Path, op: &'static str, errno: Errno) -> V4l2Error {
    if errno == Errno::NODEV || errno == Errno::IO {
        V4l2Error::Disconnected {
            path: path.to_owned(),
        }
    } else {
        V4l2Error::Ioctl {
            path: path.to_owned(),
            op,
            error: errno.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::sys;
    use super::*;

    #[test]
    fn fourcc_codes_read_as_text() {
        assert_eq!(fourcc_text(sys::PIX_FMT_YUYV), "YUYV");
        assert_eq!(fourcc_text(sys::fourcc(*b"MJPG")), "MJPG");
        assert_eq!(fourcc_text(1), "0x00000001");
    }
}
