//! # trajguide-hal-linux
//!
//! The std, Linux-facing side of trajguide.
//!
//! - [`files`] — image files (PNG, JPEG) and raw frame dumps (`.yuyv`, `.rgb`, `.bgr`) as frame
//!   sources, for the CLI and for replaying recordings.
//! - [`serial`] — a serial port (`/dev/ttyACM*`) as a non-blocking `embedded_hal_nb` device for
//!   the Roboteq driver, reopened when the device comes back.
//! - [`v4l2`] — the RealSense D415's colour camera (found from sysfs, or any `/dev/videoN`) as the
//!   core `Camera`: 640x480 YUYV at 6, 15 or 30 fps, mmap streaming, in pure Rust (ioctls through
//!   `rustix`, no libv4l or bindgen); its `unsafe` code is confined to one private module.
//! - [`camera`] — a directory of frame files as the core `Camera`, at a frame rate, for replay,
//!   and [`camera::Source`], either camera behind one type, as `trajguide drive` opens them.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod camera;
pub mod files;
pub mod serial;
pub mod v4l2;
