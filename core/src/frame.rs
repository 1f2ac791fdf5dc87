//! Borrowed camera frames.
//!
//! A [`Frame`] is a view of the caller's buffer: nothing is copied. Rows may be padded (the row
//! stride is at least `width * bytes_per_pixel`), as V4L2 drivers sometimes deliver them.

use core::fmt;

/// Layout of the pixels in a frame buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PixelFormat {
    /// Packed YUV 4:2:2, bytes `Y0 U Y1 V` per pair of pixels (V4L2 `YUYV`, what a D415 delivers).
    /// Decoded with BT.601 limited range as OpenCV's `COLOR_YUV2RGB_YUYV`. Width must be even.
    Yuyv422,
    /// Three bytes per pixel, red first.
    Rgb888,
    /// Three bytes per pixel, blue first (OpenCV's native order).
    Bgr888,
}

impl PixelFormat {
    /// Bytes one pixel occupies in a row (2 for YUYV, 3 otherwise).
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Yuyv422 => 2,
            PixelFormat::Rgb888 | PixelFormat::Bgr888 => 3,
        }
    }
}

/// Why a buffer cannot be viewed as a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum FrameError {
    /// Width or height is zero.
    Empty,
    /// The row stride is shorter than one row of pixels.
    StrideTooSmall {
        /// Bytes a row of pixels needs.
        needed: usize,
        /// The stride given.
        stride: usize,
    },
    /// The buffer is shorter than `stride * height`.
    BufferTooShort {
        /// Bytes required.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// A YUYV frame must have an even width: each U/V pair serves two pixels.
    OddYuyvWidth(usize),
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Empty => write!(f, "frame has zero width or height"),
            FrameError::StrideTooSmall { needed, stride } => {
                write!(
                    f,
                    "row stride {stride} is shorter than a row of pixels ({needed} bytes)"
                )
            }
            FrameError::BufferTooShort { needed, got } => {
                write!(
                    f,
                    "frame buffer holds {got} bytes, stride x height needs {needed}"
                )
            }
            FrameError::OddYuyvWidth(w) => write!(f, "YUYV frame width {w} is odd"),
        }
    }
}

impl core::error::Error for FrameError {}

/// A camera frame borrowed from the caller's buffer.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    format: PixelFormat,
}

/// Size, format and row stride; never the pixels.
#[cfg(feature = "defmt")]
impl defmt::Format for Frame<'_> {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(
            f,
            "{=usize}x{=usize} {} frame, stride {=usize} B",
            self.width,
            self.height,
            self.format,
            self.stride
        );
    }
}

impl<'a> Frame<'a> {
    /// Views `data` as a frame with tightly packed rows.
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        format: PixelFormat,
    ) -> Result<Self, FrameError> {
        Self::with_stride(
            data,
            width,
            height,
            width.saturating_mul(format.bytes_per_pixel()),
            format,
        )
    }

    /// Views `data` as a frame whose rows start every `stride` bytes.
    pub fn with_stride(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
        format: PixelFormat,
    ) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::Empty);
        }
        if format == PixelFormat::Yuyv422 && !width.is_multiple_of(2) {
            return Err(FrameError::OddYuyvWidth(width));
        }
        let row = width.saturating_mul(format.bytes_per_pixel());
        if stride < row {
            return Err(FrameError::StrideTooSmall {
                needed: row,
                stride,
            });
        }
        let needed = stride.saturating_mul(height);
        if data.len() < needed {
            return Err(FrameError::BufferTooShort {
                needed,
                got: data.len(),
            });
        }
        Ok(Frame {
            data,
            width,
            height,
            stride,
            format,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bytes from the start of one row to the next.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Pixel layout.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// The bytes of row `y` (exactly `width * bytes_per_pixel` long), or `None` past the bottom.
    pub fn row(&self, y: usize) -> Option<&'a [u8]> {
        if y >= self.height {
            return None;
        }
        let start = y * self.stride;
        self.data
            .get(start..start + self.width * self.format.bytes_per_pixel())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_geometry() {
        let buf = [0u8; 100];
        assert_eq!(
            Frame::new(&buf, 0, 4, PixelFormat::Rgb888).unwrap_err(),
            FrameError::Empty
        );
        assert_eq!(
            Frame::new(&buf, 5, 2, PixelFormat::Yuyv422).unwrap_err(),
            FrameError::OddYuyvWidth(5)
        );
        assert_eq!(
            Frame::new(&buf, 6, 6, PixelFormat::Rgb888).unwrap_err(),
            FrameError::BufferTooShort {
                needed: 108,
                got: 100
            }
        );
        assert_eq!(
            Frame::with_stride(&buf, 4, 2, 11, PixelFormat::Rgb888).unwrap_err(),
            FrameError::StrideTooSmall {
                needed: 12,
                stride: 11
            }
        );
        assert_eq!(
            Frame::new(&buf, usize::MAX, 2, PixelFormat::Rgb888).unwrap_err(),
            FrameError::BufferTooShort {
                needed: usize::MAX,
                got: 100
            }
        );
    }

    #[test]
    fn rows_honour_the_stride() {
        let buf: [u8; 20] = core::array::from_fn(|i| i as u8);
        let f = Frame::with_stride(&buf, 2, 2, 10, PixelFormat::Rgb888).unwrap();
        assert_eq!(f.row(1).unwrap(), &[10, 11, 12, 13, 14, 15]);
        assert!(f.row(2).is_none());
    }
}
