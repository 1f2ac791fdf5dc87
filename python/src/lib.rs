//! Python bindings of trajguide (`docs/python.md`): the robot's preprocessing, networks and
//! guide on numpy arrays, in-process, bit-identical to the CLI.
//!
//! Every class wraps the same Rust the robot runs: [`Preprocessor`] is the core
//! preprocessing, [`Model`] the fast engine of a `.tgm` model's precision, and [`Guide`] the
//! core's `Guide::step`. Errors are raised as `trajguide.Error` with the CLI's message.

#![warn(missing_docs)]

mod frame;
mod guide;
mod model;
mod preprocessor;

use pyo3::exceptions::PyException;
use pyo3::prelude::*;

pub use guide::Guide;
pub use model::Model;
pub use preprocessor::Preprocessor;

pyo3::create_exception!(
    trajguide,
    Error,
    PyException,
    "Bad input to trajguide: the message is the one the CLI prints."
);

/// An `anyhow` error as a `trajguide.Error` with the CLI's message (its causes on one line).
pub(crate) fn error(e: anyhow::Error) -> PyErr {
    Error::new_err(format!("{e:#}"))
}

/// A `trajguide.Error` with `message`.
pub(crate) fn fail(message: impl Into<String>) -> PyErr {
    Error::new_err(message.into())
}

/// The module `trajguide`.
#[pymodule]
fn trajguide(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "SHIPPED_MODELS",
        trajguide_tools::assets::SHIPPED
            .iter()
            .map(|(name, _)| *name)
            .collect::<Vec<_>>(),
    )?;
    m.add_class::<Preprocessor>()?;
    m.add_class::<Model>()?;
    m.add_class::<Guide>()?;
    m.add_function(wrap_pyfunction!(frame::read_frame, m)?)?;
    Ok(())
}
