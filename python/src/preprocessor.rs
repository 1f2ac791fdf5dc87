//! `trajguide.Preprocessor`: a frame to the grid the network reads, as on the robot.

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use trajguide_core::preprocess::Grid;
use trajguide_core::{Config, Tree, TreeSet};
use trajguide_tools::assets;
use trajguide_tools::pipeline::{self, MAX_WIDTH, PreprocessArgs};

use crate::frame::{Pixels, uint8_array};
use crate::{error, fail};

/// The preprocessing's kernel bound: blur sizes up to 7, as the CLI.
pub(crate) type Pre = trajguide_core::Preprocessor<MAX_WIDTH, 1, 7>;

/// Preprocessor(tree=None, blur=5, threshold=127, grid=(32, 32), roi=None, color=None)
/// --
///
/// The robot's preprocessing: Gaussian blur, HSV, the colour tree, and the grid of area
/// means binarised at `threshold`. `grid` is `(width, height)` in cells, as the CLI's
/// `--grid WxH`; `roi` is `(x, y, width, height)` in pixels. `tree` is a tree file (the
/// first tree is followed, or the one named `color`); without it, the shipped tree of
/// `color` tape (yellow by default).
#[pyclass(module = "trajguide")]
pub struct Preprocessor {
    pre: Box<Pre>,
    config: Config,
    tree: Tree,
}

#[pymethods]
impl Preprocessor {
    #[new]
    #[pyo3(signature = (tree=None, blur=5, threshold=127, grid=(32, 32), roi=None, color=None))]
    fn new(
        tree: Option<PathBuf>,
        blur: usize,
        threshold: u8,
        grid: (usize, usize),
        roi: Option<(usize, usize, usize, usize)>,
        color: Option<&str>,
    ) -> PyResult<Self> {
        let config = config(blur, threshold, grid, roi)?;
        let trees = load_trees(tree, color).map_err(error)?;
        Ok(Preprocessor {
            pre: Box::default(),
            config,
            tree: trees.trees()[0].clone(),
        })
    }

    /// grid(frame, format="rgb") -> numpy.ndarray
    /// --
    ///
    /// The `(height, width)` uint8 grid of 0 and 1 for `frame`: `(H, W, 3)` RGB or BGR, or
    /// YUYV as `(H, W, 2)` or `(H, 2W)`, uint8. Bit-identical to `trajguide preprocess`.
    #[pyo3(signature = (frame, format="rgb"))]
    fn grid<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        format: &str,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        let array = uint8_array(frame, "frame")?;
        let pixels = Pixels::of(&array, format)?;
        let frame = pixels.frame()?;
        pipeline::check_roi_fits(&self.config, frame.width(), frame.height()).map_err(error)?;
        let (pre, tree, config) = (&mut self.pre, &self.tree, &self.config);
        let grid = pixels.with_frame(py, |frame| {
            pre.process(&frame, core::slice::from_ref(tree), config)
                .map(|out| out.grid(0).copied())
        })?;
        let grid = grid
            .map_err(|e| fail(format!("preprocess: {e}")))?
            .ok_or_else(|| fail("preprocess: no grid"))?;
        grid_array(py, &grid)
    }

    /// The preprocessing settings: `blur`, `threshold`, `grid` `(width, height)`, `roi`, and
    /// the name of the colour tree.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let d = settings_dict(py, &self.config)?;
        d.set_item("tree", self.tree.name())?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let c = &self.config;
        format!(
            "Preprocessor(tree={:?}, blur={}, threshold={}, grid=({}, {}), roi={:?})",
            self.tree.name(),
            c.blur.size(),
            c.threshold,
            c.grid_width,
            c.grid_height,
            c.roi.map(|r| (r.x, r.y, r.width, r.height)),
        )
    }
}

/// The pipeline configuration of the constructor's arguments, checked as the CLI checks them.
pub(crate) fn config(
    blur: usize,
    threshold: u8,
    (w, h): (usize, usize),
    roi: Option<(usize, usize, usize, usize)>,
) -> PyResult<Config> {
    PreprocessArgs {
        blur,
        binarize: threshold,
        grid: format!("{w}x{h}"),
        roi: roi.map(|(x, y, w, h)| format!("{x},{y},{w},{h}")),
    }
    .config()
    .map_err(error)
}

/// The tree set to follow (one tree): from `file` (its first tree, or the one named `color`),
/// or the shipped tree of `color` tape.
pub(crate) fn load_trees(file: Option<PathBuf>, color: Option<&str>) -> anyhow::Result<TreeSet> {
    let trees = match (file, color) {
        (None, color) => assets::default_tree(color.unwrap_or("yellow"))?,
        (Some(p), Some(color)) => assets::tree_for(color, Some(&p))?,
        (Some(p), None) => {
            let all = assets::read_tree(&p)?;
            let Some(first) = all.trees().first() else {
                anyhow::bail!("{}: the tree set is empty", p.display());
            };
            let mut one = TreeSet::new();
            one.push(first.clone())
                .map_err(|(_, e)| anyhow::anyhow!("{e}"))?;
            one
        }
    };
    anyhow::ensure!(!trees.trees().is_empty(), "the tree set is empty");
    Ok(trees)
}

/// A grid as a `(height, width)` uint8 array of 0 and 1.
pub(crate) fn grid_array<'py>(py: Python<'py>, grid: &Grid) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let cells: Vec<u8> = (0..grid.len()).map(|i| u8::from(grid.bit(i))).collect();
    PyArray1::from_vec(py, cells).reshape([grid.height(), grid.width()])
}

/// A pipeline configuration as a dict (`Preprocessor.settings`, `Model.info`).
pub(crate) fn settings_dict<'py>(
    py: Python<'py>,
    c: &Config,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let d = pyo3::types::PyDict::new(py);
    d.set_item("blur", c.blur.size())?;
    d.set_item("threshold", c.threshold)?;
    d.set_item("grid", (c.grid_width, c.grid_height))?;
    d.set_item("roi", c.roi.map(|r| (r.x, r.y, r.width, r.height)))?;
    Ok(d)
}
