//! `trajguide.Guide`: the robot's whole step (`Guide::step`) on frames handed in from Python.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use trajguide_core::control::baseline::Baseline;
use trajguide_core::guide::{Guide as Core, LABEL_SPEEDS, Steer, unit_direction};
use trajguide_core::hal::{Camera, Captured, ErrorKind, Instant};
use trajguide_core::preprocess::Grid;
use trajguide_core::tree::Follow;
use trajguide_core::{Config, Frame};
use trajguide_tools::network::Scratch;
use trajguide_tools::pipeline::{self, MAX_WIDTH};
use trajguide_tools::robot::{LastCommand, NoEStop, settings};

use crate::frame::{Pixels, uint8_array};
use crate::model::{Loaded, Model};
use crate::preprocessor::{grid_array, load_trees};
use crate::{error, fail};

/// Guide(model="mlp", tree=None, config=None, color=None)
/// --
///
/// The robot's loop without its devices: each `step` runs preprocessing, the line rule, the
/// network (or the PID baseline), the control law and the safety machine on one frame, as
/// `trajguide drive` does, and returns the wheel command instead of sending it.
///
/// `model` is a `Model`, a shipped name, a `.tgm` path or `"baseline"`; the preprocessing is
/// the one the model was trained with (the defaults for the baseline). `tree` and `color`
/// choose the colour tree as for `Preprocessor`; `config` is a `robot.json` (speeds,
/// geometry, safety, line rule), the CLI's `--config`.
#[pyclass(module = "trajguide")]
pub struct Guide {
    guide: Box<Core<Owned, MAX_WIDTH, 1, 7>>,
    last_now: Option<u64>,
}

#[pymethods]
impl Guide {
    #[new]
    #[pyo3(signature = (model=None, tree=None, config=None, color=None))]
    fn new(
        model: Option<&Bound<'_, PyAny>>,
        tree: Option<PathBuf>,
        config: Option<PathBuf>,
        color: Option<&str>,
    ) -> PyResult<Self> {
        let loaded = match model {
            None => Some(Arc::new(Loaded::read("mlp").map_err(error)?)),
            Some(m) => match m.cast::<Model>() {
                Ok(m) => Some(m.try_borrow()?.loaded.clone()),
                Err(_) => {
                    let what = "model must be a trajguide.Model, a shipped name, a .tgm path \
                                or \"baseline\"";
                    let path: PathBuf = m.extract().map_err(|_| fail(what))?;
                    match path.to_str() {
                        Some("baseline") => None,
                        Some(name) => Some(Arc::new(Loaded::read(name).map_err(error)?)),
                        None => return Err(fail(format!("{}: not UTF-8", path.display()))),
                    }
                }
            },
        };
        let trees = load_trees(tree, color).map_err(error)?;
        let preprocess = match &loaded {
            Some(l) => pipeline::config_of(&l.model().preprocess()).map_err(error)?,
            None => Config::new(),
        };
        let (robot, _) = settings::read(config.as_deref()).map_err(error)?;
        let robot = robot.validate().map_err(|e| fail(e.to_string()))?;
        let steer = Owned::new(loaded).map_err(error)?;
        Ok(Guide {
            guide: Box::new(Core::new(preprocess, trees, Follow::Index(0), steer, robot)),
            last_now: None,
        })
    }

    /// step(frame, now_s, format="rgb") -> dict
    /// --
    ///
    /// One step on `frame` (as for `Preprocessor.grid`) taken at `now_s` seconds, which must
    /// not go back. Returns `wheels_rpm` `(left, right)`, `state`, `transition` (the reason
    /// of a change of state, or None), `sight` (why no line was seen, or None), `raw` (the
    /// network's `(linear, angular)`, or None), `direction`, `grid` (what the network read,
    /// `(height, width)` uint8) and `frame_error`: what `trajguide stream` writes per frame.
    #[pyo3(signature = (frame, now_s, format="rgb"))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        now_s: f64,
        format: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        if !(now_s.is_finite() && (0.0..1.8e13).contains(&now_s)) {
            return Err(fail(format!(
                "now_s is {now_s:?}, out of range (0 s up to 1.8e13 s)"
            )));
        }
        // Rounded, as `stream` times frame n at exactly n / fps seconds.
        let now = (now_s * 1e6).round() as u64;
        if let Some(last) = self.last_now.filter(|&l| now < l) {
            return Err(fail(format!(
                "now_s went back: {now_s:?} s after {:?} s",
                last as f64 / 1e6
            )));
        }
        let array = uint8_array(frame, "frame")?;
        let pixels = Pixels::of(&array, format)?;
        self.last_now = Some(now);
        let guide = &mut self.guide;
        let (r, raw, grid) = pixels.with_frame(py, |frame| {
            let mut camera = OneFrame(Some(frame));
            let mut wheels = LastCommand::default();
            let r = guide.step(Instant(now), &mut camera, &mut wheels, &mut NoEStop);
            let s = guide.steering();
            (r, s.raw.take(), s.grid.take())
        })?;
        let d = PyDict::new(py);
        d.set_item("wheels_rpm", (r.command.left_rpm, r.command.right_rpm))?;
        d.set_item("state", format!("{:?}", r.state))?;
        d.set_item("transition", r.transition.map(|t| t.reason.to_string()))?;
        d.set_item("sight", r.sight.map(|s| s.to_string()))?;
        d.set_item("raw", raw.map(|[l, a]| (l, a)))?;
        d.set_item("direction", r.direction)?;
        d.set_item("grid", grid.map(|g| grid_array(py, &g)).transpose()?)?;
        d.set_item("frame_error", r.frame_error.map(|e| e.to_string()))?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!("Guide(state={:?})", self.guide.state())
    }
}

/// The camera: the one frame handed to this step.
struct OneFrame<'a>(Option<Frame<'a>>);

impl Camera for OneFrame<'_> {
    type Error = ErrorKind;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, ErrorKind> {
        let frame = self.0.take().ok_or(nb::Error::WouldBlock)?;
        Ok(Captured {
            frame,
            timestamp: now,
        })
    }
}

/// Steering that owns its model (a Python object outlives any borrow): the core's network
/// steering, or the baseline, keeping what it steered from for the step's report.
struct Owned {
    model: Option<(Arc<Loaded>, Scratch)>,
    baseline: Baseline,
    raw: Option<[f32; 2]>,
    grid: Option<Grid>,
}

impl Owned {
    fn new(model: Option<Arc<Loaded>>) -> anyhow::Result<Owned> {
        let model = match model {
            Some(l) => {
                let scratch = Scratch::for_model(l.model())?;
                Some((l, scratch))
            }
            None => None,
        };
        Ok(Owned {
            model,
            baseline: Baseline::default(),
            raw: None,
            grid: None,
        })
    }
}

impl Steer for Owned {
    fn steer(&mut self, grid: &Grid, now: Instant) -> Option<(f32, f32)> {
        self.grid = Some(*grid);
        let Some((loaded, scratch)) = &mut self.model else {
            return self.baseline.steer(grid, now);
        };
        let out = scratch.network(loaded.model()).ok()?.steering_output(grid);
        self.raw = out;
        out.and_then(unit_direction)
    }

    fn reference(&self) -> Option<(f32, f32)> {
        self.model.as_ref().map(|_| LABEL_SPEEDS)
    }
}
