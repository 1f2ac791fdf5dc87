#![doc = include_str!("../README.md")]
//!
//! ## Crate layout
//!
//! 1. [`frame`] — a borrowed camera frame: size, row stride, pixel format (YUYV, RGB, BGR).
//! 2. [`preprocess`] — the fused streaming pass into a [`preprocess::Grid`], with row ring
//!    buffers instead of full-frame copies.
//! 3. [`tree`] — the learned per-colour decision trees, their JSON, and the choice of colour.
//! 4. [`nn`] — the networks (MLP, 1D CNN; f32 and int8) from validated model files.
//! 5. [`control`] — control law, PID baseline and the safety state machine.
//! 6. [`roboteq`] — the motor controller's serial protocol: wheel commands out, typed replies
//!    in; the driver is itself a [`hal::Drive`].
//! 7. [`hal`] — camera, drive and time: every device call takes the loop's `now`, nothing here
//!    reads a clock; [`guide`] — the whole loop in one `step`.
//!
//! Nothing here panics on input data: every fallible step returns a small error enum that
//! implements [`core::fmt::Display`] and [`core::error::Error`] and names what was wrong.
//! Error and configuration types are `#[non_exhaustive]` (configurations build from
//! `Default`), and with the `defmt` feature every type a firmware logs — errors, settings,
//! reports, states, commands — implements `defmt::Format`.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod control;
mod cpu;
pub mod frame;
pub mod guide;
pub mod hal;
pub mod nn;
pub mod preprocess;
pub mod roboteq;
pub mod tree;

pub use frame::{Frame, FrameError, PixelFormat};
pub use preprocess::{Config, Grid, PreprocessError, Preprocessor, Processed, Roi};
pub use tree::{ColorSelector, Tree, TreeError, TreeSet};
