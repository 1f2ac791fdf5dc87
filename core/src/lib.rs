//! # trajguide-core
//!
//! The allocation-free heart of trajguide: everything a robot needs between a camera frame and a
//! wheel command, usable from `#![no_std]` firmware without an allocator.
//!
//! The modules follow the data flow of one frame:
//!
//! 1. [`frame`] — a borrowed camera frame: size, row stride, pixel format (YUYV, RGB, BGR).
//! 2. [`preprocess`] — the fused streaming pass: YUYV→RGB, Gaussian blur, RGB→HSV, colour tree,
//!    area downsample and binarisation into a [`preprocess::Grid`], bit-identical to OpenCV's 8-bit
//!    functions (see `SPEC.md` section 2), with row ring buffers instead of full-frame copies.
//! 3. [`tree`] — the learned per-colour decision trees that classify a pixel as line / not line,
//!    their JSON form, and the choice of which colour to follow.
//!
//! Later stages (inference, control, the Roboteq protocol and the HAL traits) build on the grid.
//!
//! ## Errors
//! Nothing in this crate panics on input data: every fallible step returns a small error enum that
//! implements [`core::fmt::Display`] and [`core::error::Error`] and names what was wrong.
//!
//! ## Features
//! - `defmt`: derive `defmt::Format` on public types.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod frame;
pub mod preprocess;
pub mod tree;

pub use frame::{Frame, FrameError, PixelFormat};
pub use preprocess::{Config, Grid, PreprocessError, Preprocessor, Processed, Roi};
pub use tree::{ColorSelector, Tree, TreeError, TreeSet};
