//! `trajguide.Model`: a `.tgm` model (or a shipped one) on the fast engine of its precision.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use trajguide_core::nn::Model as Parsed;
use trajguide_core::preprocess::Grid;
use trajguide_tools::network::Scratch;
use trajguide_tools::{assets, pipeline};

use crate::frame::{shape_text, uint8_array};
use crate::preprocessor::settings_dict;
use crate::{error, fail};

self_cell::self_cell!(
    /// A model file's bytes and the model parsed from them.
    pub(crate) struct Loaded {
        owner: Vec<u8>,
        #[covariant]
        dependent: Parsed,
    }
);

impl Loaded {
    /// Reads a shipped model's name or a `.tgm` path, with the CLI's messages.
    pub(crate) fn read(name_or_path: &str) -> anyhow::Result<Loaded> {
        let path = PathBuf::from(name_or_path);
        let bytes = assets::model_bytes(&path)?;
        let loaded = Loaded::try_new(bytes, |b| Parsed::parse(b))
            .map_err(|e| anyhow::anyhow!("{name_or_path}: {e}"))?;
        // Refused now rather than at the first grid: a model the fast engines cannot run.
        Scratch::for_model(loaded.borrow_dependent())
            .map_err(|e| anyhow::anyhow!("{name_or_path}: {e:#}"))?;
        Ok(loaded)
    }

    /// The parsed model.
    pub(crate) fn model(&self) -> &Parsed<'_> {
        self.borrow_dependent()
    }
}

/// Model(path_or_name)
/// --
///
/// A trained model: a `.tgm` file, or a shipped model by name (`mlp`, `mlp-f32`, `cnn`,
/// `cnn-f32`), run on the same fast engine as on the robot.
#[pyclass(module = "trajguide")]
pub struct Model {
    pub(crate) loaded: Arc<Loaded>,
    pub(crate) name: String,
    scratch: Scratch,
}

impl Model {
    /// Loads `name_or_path`.
    pub(crate) fn load(name_or_path: &str) -> PyResult<Model> {
        let loaded = Loaded::read(name_or_path).map_err(error)?;
        let scratch = Scratch::for_model(loaded.model()).map_err(error)?;
        Ok(Model {
            loaded: Arc::new(loaded),
            name: name_or_path.to_owned(),
            scratch,
        })
    }
}

#[pymethods]
impl Model {
    #[new]
    fn new(path_or_name: PathBuf) -> PyResult<Self> {
        let s = path_or_name
            .to_str()
            .ok_or_else(|| fail(format!("{}: not UTF-8", path_or_name.display())))?;
        Model::load(s)
    }

    /// infer(grid) -> tuple[float, float]
    /// --
    ///
    /// The network's raw outputs `(linear, angular)` for `grid`: a uint8 array of 0 and 1,
    /// `(height, width)` as `Preprocessor.grid` returns, or flat. As `trajguide model infer`.
    fn infer(&mut self, py: Python<'_>, grid: &Bound<'_, PyAny>) -> PyResult<(f32, f32)> {
        let model = self.loaded.model();
        let g = grid_of(model, grid)?;
        let mut net = self.scratch.network(model).map_err(error)?;
        let mut out = [0f32; 2];
        py.detach(|| net.run(&g, &mut out))
            .map_err(|e| fail(format!("model: {e}")))?;
        Ok((out[0], out[1]))
    }

    /// What the model is: `precision` (`int8` or `f32`), `parameters`, `inputs`, `outputs`,
    /// `layers`, the `preprocess` settings it was trained with (checked against the robot's),
    /// the `tree` it was trained with (for information), and its `provenance`.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.loaded.model();
        let d = PyDict::new(py);
        d.set_item("precision", if m.is_int8() { "int8" } else { "f32" })?;
        d.set_item("parameters", m.parameters())?;
        d.set_item("inputs", m.inputs())?;
        d.set_item("outputs", m.outputs())?;
        d.set_item("layers", m.layers().len())?;
        let config = pipeline::config_of(&m.preprocess()).map_err(error)?;
        d.set_item("preprocess", settings_dict(py, &config)?)?;
        d.set_item("tree", m.tree())?;
        d.set_item("provenance", m.provenance())?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let m = self.loaded.model();
        format!(
            "Model({:?}: {}, {} parameters)",
            self.name,
            if m.is_int8() { "int8" } else { "f32" },
            m.parameters()
        )
    }
}

/// The model's input grid from a numpy array of 0 and 1, `(height, width)` or flat.
fn grid_of(model: &Parsed<'_>, value: &Bound<'_, PyAny>) -> PyResult<Grid> {
    let p = model.preprocess();
    let (w, h) = (usize::from(p.grid_width), usize::from(p.grid_height));
    // A bool grid is the same grid.
    if let Ok(bits) = value.extract::<numpy::PyReadonlyArrayDyn<'_, bool>>() {
        let cells: Vec<u8> = bits.as_array().iter().map(|&b| u8::from(b)).collect();
        let array = numpy::PyArray1::from_vec(value.py(), cells)
            .reshape(bits.shape().to_vec())?
            .into_any();
        return grid_of(model, &array);
    }
    let array = uint8_array(value, "grid (or a bool array)")?;
    let shape = array.shape();
    if shape != [h, w] && shape != [w * h] {
        return Err(fail(format!(
            "grid: the model reads a {w}x{h} grid, shape ({h}, {w}) or ({}); got {}",
            w * h,
            shape_text(shape)
        )));
    }
    let mut grid = Grid::new(w, h);
    for (i, &v) in array.as_array().iter().enumerate() {
        match v {
            0 | 1 => grid.set_bit(i, v == 1),
            other => {
                return Err(fail(format!("grid: cell {i} is {other}, expected 0 or 1")));
            }
        }
    }
    Ok(grid)
}
