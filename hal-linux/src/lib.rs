//! # trajguide-hal-linux
//!
//! The std, Linux-facing side of trajguide.
//!
//! - [`files`] — image files (PNG, JPEG) and raw frame dumps (`.yuyv`, `.rgb`, `.bgr`) as frame
//!   sources, for the CLI and for replaying recordings.
//! - [`serial`] — a serial port (`/dev/ttyACM*`) as a non-blocking `embedded_hal_nb` device for
//!   the Roboteq driver, reopened when the device comes back.
//! - [`camera`] — a directory of frame files as the core `Camera`, at a frame rate, for replay.
//!
//! The V4L2 camera (D415 colour node) and the Roboteq serial port arrive with the robot issue.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod camera;
pub mod files;
pub mod serial;
