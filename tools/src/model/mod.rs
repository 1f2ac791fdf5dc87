//! Models as the training frameworks describe them, and their lowering to `.tgm` files.
//!
//! - [`source`] — a sequential model in Keras terms (Dense, Conv1D, MaxPooling1D,
//!   BatchNormalization, Dropout, Reshape, Flatten) with `f32` weights, and its Keras parameter
//!   count.
//! - [`safetensors`], [`onnx`], [`keras`] (with [`hdf5`]) — pure-Rust readers of trajguide
//!   safetensors, ONNX, Keras 3 `.keras` and legacy `.h5` files into a source model.
//! - [`lower`] — folds BatchNorm, drops Dropout and Reshape, fuses consecutive linear maps.
//! - [`quantize`] — post-training int8 quantisation calibrated on dataset rows.
//! - [`tgm`] — the one encoder of lowered (f32) or quantised (int8) layers as a `.tgm` file with
//!   the preprocessing settings and provenance (also re-exported as `lower::encode` and
//!   `quantize::encode`).

pub mod hdf5;
pub mod keras;
pub mod lower;
pub mod onnx;
pub mod quantize;
pub mod safetensors;
pub mod source;
pub mod tgm;
