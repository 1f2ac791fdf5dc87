//! # trajguide-hal-linux
//!
//! The std, Linux-facing side of trajguide.
//!
//! - [`files`] — image files (PNG, JPEG) and raw frame dumps (`.yuyv`, `.rgb`, `.bgr`) as frame
//!   sources, for the CLI and for replaying recordings.
//!
//! The V4L2 camera (D415 colour node) and the Roboteq serial port arrive with the robot issue.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod files;
