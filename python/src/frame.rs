//! Frames from numpy: `(H, W, 3)` RGB or BGR, and YUYV as `(H, W, 2)` or `(H, 2W)`, uint8.
//! A C-contiguous array is read in place; any other layout is copied once.

use std::borrow::Cow;
use std::path::PathBuf;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use trajguide_core::{Frame, PixelFormat};
use trajguide_hal_linux::files;

use crate::fail;

/// The pixel bytes of a numpy frame, with its size and format.
pub(crate) struct Pixels<'a> {
    data: Cow<'a, [u8]>,
    width: usize,
    height: usize,
    format: PixelFormat,
}

impl<'a> Pixels<'a> {
    /// Reads `array` as a frame in `format` (`rgb`, `bgr` or `yuyv`).
    pub(crate) fn of(array: &'a PyReadonlyArrayDyn<'_, u8>, format: &str) -> PyResult<Self> {
        let format = match format.to_ascii_lowercase().as_str() {
            "rgb" => PixelFormat::Rgb888,
            "bgr" => PixelFormat::Bgr888,
            "yuyv" => PixelFormat::Yuyv422,
            other => {
                return Err(fail(format!("format `{other}` is not rgb, bgr or yuyv")));
            }
        };
        let shape = array.shape();
        let shown = shape_text(shape);
        let (width, height) = match (format, shape) {
            (PixelFormat::Yuyv422, &[h, w, 2]) => (w, h),
            (PixelFormat::Yuyv422, &[h, w2]) if w2 % 2 == 0 => (w2 / 2, h),
            (PixelFormat::Yuyv422, _) => {
                return Err(fail(format!(
                    "a yuyv frame is a uint8 array of shape (H, W, 2) or (H, 2W); got {shown}"
                )));
            }
            (_, &[h, w, 3]) => (w, h),
            _ => {
                return Err(fail(format!(
                    "an rgb or bgr frame is a uint8 array of shape (H, W, 3); got {shown}"
                )));
            }
        };
        // `as_slice` also takes Fortran order, whose bytes are not the frame's rows.
        let data = match array.as_slice() {
            Ok(s) if array.is_c_contiguous() => Cow::Borrowed(s),
            _ => Cow::Owned(array.as_array().iter().copied().collect()),
        };
        Ok(Pixels {
            data,
            width,
            height,
            format,
        })
    }

    /// Runs `f` on these pixels' frame: without the GIL when they are a copy, with it when
    /// they are the caller's array read in place (another Python thread could write into it
    /// meanwhile otherwise).
    pub(crate) fn with_frame<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(Frame<'_>) -> T + Send,
    ) -> PyResult<T> {
        let frame = self.frame()?;
        Ok(match self.data {
            Cow::Borrowed(_) => f(frame),
            Cow::Owned(_) => py.detach(|| f(frame)),
        })
    }

    /// The core's view of these pixels.
    pub(crate) fn frame(&self) -> PyResult<Frame<'_>> {
        Frame::new(&self.data, self.width, self.height, self.format)
            .map_err(|e| fail(format!("frame: {e}")))
    }
}

/// A shape as Python writes it: `(240, 320)`, `(5,)`.
pub(crate) fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
            format!("({})", parts.join(", "))
        }
    }
}

/// Extracts a uint8 numpy array, or says what a frame must be.
pub(crate) fn uint8_array<'py>(
    value: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, u8>> {
    value.extract().map_err(|_| {
        let kind = value
            .getattr("dtype")
            .map(|d| format!("a numpy array of {d}"))
            .unwrap_or_else(|_| {
                value
                    .get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            });
        fail(format!("{what} must be a numpy uint8 array; got {kind}"))
    })
}

/// read_frame(path, width=None, height=None) -> tuple[numpy.ndarray, str]
/// --
///
/// Reads a frame file as the CLI's file camera does: `.png` and `.jpg`, or raw `.yuyv`,
/// `.rgb` and `.bgr` of `width` x `height` pixels (as the CLI's `--width` and `--height`).
/// Returns the pixels, `(H, W, 3)`, or `(H, W, 2)` for YUYV, and the format name to pass to
/// `Preprocessor.grid` or `Guide.step`.
#[pyfunction]
#[pyo3(signature = (path, width=None, height=None))]
pub(crate) fn read_frame(
    py: Python<'_>,
    path: PathBuf,
    width: Option<usize>,
    height: Option<usize>,
) -> PyResult<(Py<PyAny>, &'static str)> {
    let raw = match (width, height) {
        (Some(width), Some(height)) => Some(files::RawSpec {
            width,
            height,
            format: None,
        }),
        (None, None) => None,
        _ => return Err(fail("a raw frame needs both width and height")),
    };
    let f = files::load(&path, raw).map_err(|e| fail(e.to_string()))?;
    let (channels, name) = match f.format {
        PixelFormat::Rgb888 => (3, "rgb"),
        PixelFormat::Bgr888 => (3, "bgr"),
        PixelFormat::Yuyv422 => (2, "yuyv"),
    };
    let (w, h) = (f.width, f.height);
    let array = PyArray1::from_vec(py, f.data).reshape([h, w, channels])?;
    Ok((array.into_any().unbind(), name))
}
