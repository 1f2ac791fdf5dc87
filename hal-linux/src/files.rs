//! Frames from files.
//!
//! PNG and JPEG files are decoded to RGB with the `image` crate. JPEG decoders differ in the last
//! bit between libraries (IDCT and chroma upsampling), so a JPEG decoded here may differ slightly
//! from what `cv2.imread` gives; the bit-exactness promise of the preprocessing starts from the
//! decoded pixels. Raw dumps (`.yuyv`, `.rgb`, `.bgr`, tightly packed rows) need their size.

use std::fmt;
use std::path::{Path, PathBuf};

use trajguide_core::{Frame, FrameError, PixelFormat};

/// A frame that owns its pixels.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OwnedFrame {
    /// Pixel bytes, rows tightly packed.
    pub data: Vec<u8>,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Pixel layout.
    pub format: PixelFormat,
}

impl OwnedFrame {
    /// Borrows the pixels as a core [`Frame`].
    pub fn frame(&self) -> Result<Frame<'_>, FrameError> {
        Frame::new(&self.data, self.width, self.height, self.format)
    }

    /// The pixels as RGB bytes (converting YUYV and BGR with the core's exact conversions).
    pub fn to_rgb(&self) -> Vec<u8> {
        match self.format {
            PixelFormat::Rgb888 => self.data.clone(),
            PixelFormat::Bgr888 => self
                .data
                .chunks_exact(3)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect(),
            PixelFormat::Yuyv422 => self
                .data
                .chunks_exact(4)
                .flat_map(|m| {
                    let [a, b, c] = trajguide_core::preprocess::color::yuv_to_rgb(m[0], m[1], m[3]);
                    let [d, e, f] = trajguide_core::preprocess::color::yuv_to_rgb(m[2], m[1], m[3]);
                    [a, b, c, d, e, f]
                })
                .collect(),
        }
    }
}

/// Size and layout of a raw frame file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawSpec {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Layout; `None` takes it from the file extension.
    pub format: Option<PixelFormat>,
}

/// Why a frame file could not be read.
#[derive(Debug)]
pub enum FileError {
    /// The file could not be read.
    Io(PathBuf, std::io::Error),
    /// The image could not be decoded.
    Decode(PathBuf, image::ImageError),
    /// A JPEG that is truncated or corrupt (strict decoding).
    CorruptJpeg(PathBuf, String),
    /// A raw file was given without `--width`/`--height`.
    RawNeedsSize(PathBuf),
    /// A raw file's length does not match its stated size.
    RawSize {
        /// File.
        path: PathBuf,
        /// Bytes expected.
        expected: usize,
        /// Bytes found.
        got: usize,
    },
    /// The extension is none of png, jpg, jpeg, yuyv, rgb, bgr, and no format was given.
    UnknownKind(PathBuf),
}

impl fmt::Display for FileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FileError::Io(p, e) => write!(f, "{}: {e}", p.display()),
            FileError::Decode(p, e) => write!(f, "{}: cannot decode image: {e}", p.display()),
            FileError::CorruptJpeg(p, e) => {
                write!(f, "{}: truncated or corrupt JPEG: {e}", p.display())
            }
            FileError::RawNeedsSize(p) => {
                write!(f, "{}: a raw frame needs --width and --height", p.display())
            }
            FileError::RawSize {
                path,
                expected,
                got,
            } => write!(
                f,
                "{}: raw frame is {got} bytes, the given size needs {expected}",
                path.display()
            ),
            FileError::UnknownKind(p) => write!(
                f,
                "{}: unknown frame type (expected .png, .jpg, .yuyv, .rgb, .bgr or --format)",
                p.display()
            ),
        }
    }
}

impl std::error::Error for FileError {}

fn raw_format(path: &Path) -> Option<PixelFormat> {
    match extension(path).as_str() {
        "yuyv" | "yuv" => Some(PixelFormat::Yuyv422),
        "rgb" => Some(PixelFormat::Rgb888),
        "bgr" => Some(PixelFormat::Bgr888),
        _ => None,
    }
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Whether `path` looks like a frame file this module reads.
pub fn is_frame_file(path: &Path) -> bool {
    matches!(extension(path).as_str(), "png" | "jpg" | "jpeg") || raw_format(path).is_some()
}

/// Reads one frame. Image files ignore `raw` unless it names a format; raw files need it.
pub fn load(path: &Path, raw: Option<RawSpec>) -> Result<OwnedFrame, FileError> {
    let bytes = std::fs::read(path).map_err(|e| FileError::Io(path.to_owned(), e))?;
    let format = raw.and_then(|r| r.format).or_else(|| raw_format(path));
    match format {
        Some(format) => {
            let spec = raw.ok_or_else(|| FileError::RawNeedsSize(path.to_owned()))?;
            let expected = spec.width * spec.height * format.bytes_per_pixel();
            if bytes.len() != expected {
                return Err(FileError::RawSize {
                    path: path.to_owned(),
                    expected,
                    got: bytes.len(),
                });
            }
            Ok(OwnedFrame {
                data: bytes,
                width: spec.width,
                height: spec.height,
                format,
            })
        }
        None if matches!(extension(path).as_str(), "png" | "jpg" | "jpeg") => decode(path, &bytes),
        None => Err(FileError::UnknownKind(path.to_owned())),
    }
}

/// Decodes PNG or JPEG bytes to an RGB frame.
///
/// A JPEG is decoded strictly: a file cut short (no end-of-image marker), or one whose
/// markers or entropy data do not decode, is an error, where a lenient decoder fills the rest
/// with grey. JPEG has no checksum: a flipped bit in the entropy data almost always still
/// decodes (none of 40 single-bit flips was caught when measured) and cannot be detected. A
/// PNG's chunk checksums are checked by the PNG decoder.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<OwnedFrame, FileError> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return decode_jpeg(path, bytes);
    }
    let img = image::load_from_memory(bytes)
        .map_err(|e| FileError::Decode(path.to_owned(), e))?
        .into_rgb8();
    Ok(OwnedFrame {
        width: img.width() as usize,
        height: img.height() as usize,
        data: img.into_raw(),
        format: PixelFormat::Rgb888,
    })
}

/// Largest JPEG side decoded (pixels): bounds the memory a crafted header can ask for.
pub const MAX_JPEG_SIDE: usize = 8192;

fn decode_jpeg(path: &Path, bytes: &[u8]) -> Result<OwnedFrame, FileError> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let corrupt = |e: &dyn fmt::Display| FileError::CorruptJpeg(path.to_owned(), e.to_string());
    // Some cameras pad a frame with zeros after its end marker.
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    if !bytes[..end].ends_with(&[0xFF, 0xD9]) {
        return Err(corrupt(&"no end-of-image marker (the file is cut short)"));
    }
    let options = DecoderOptions::default()
        .set_strict_mode(true)
        .set_max_width(MAX_JPEG_SIDE)
        .set_max_height(MAX_JPEG_SIDE)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let data = decoder.decode().map_err(|e| corrupt(&format!("{e:?}")))?;
    let (width, height) = decoder
        .dimensions()
        .ok_or_else(|| corrupt(&"no image size"))?;
    if data.len() != width * height * 3 {
        return Err(corrupt(&"decoded size does not match the header"));
    }
    Ok(OwnedFrame {
        width,
        height,
        data,
        format: PixelFormat::Rgb888,
    })
}

/// The frame files of a directory, sorted by file name.
pub fn list(dir: &Path) -> Result<Vec<PathBuf>, FileError> {
    let rd = std::fs::read_dir(dir).map_err(|e| FileError::Io(dir.to_owned(), e))?;
    let mut files = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| FileError::Io(dir.to_owned(), e))?;
        let p = entry.path();
        if p.is_file() && is_frame_file(&p) {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg_of_a_frame() -> (Vec<u8>, image::RgbImage) {
        let img = image::RgbImage::from_fn(96, 64, |x, y| {
            image::Rgb([(x * 2) as u8, (y * 3) as u8, ((x + y) % 256) as u8])
        });
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
            .encode_image(&img)
            .unwrap();
        (bytes, img)
    }

    #[test]
    fn a_whole_jpeg_decodes_as_the_image_crate_does() {
        let (bytes, _) = jpeg_of_a_frame();
        let ours = decode(Path::new("a.jpg"), &bytes).unwrap();
        let theirs = image::load_from_memory(&bytes).unwrap().into_rgb8();
        assert_eq!((ours.width, ours.height), (96, 64));
        assert_eq!(ours.data, theirs.into_raw());
        let mut padded = bytes.clone();
        padded.extend([0u8; 7]);
        assert!(decode(Path::new("a.jpg"), &padded).is_ok());
    }

    #[test]
    fn a_truncated_or_corrupt_jpeg_is_an_error() {
        let (bytes, _) = jpeg_of_a_frame();
        for cut in [bytes.len() / 10, bytes.len() / 2, bytes.len() - 2] {
            let e = decode(Path::new("cut.jpg"), &bytes[..cut]).unwrap_err();
            assert!(
                e.to_string().contains("cut.jpg: truncated or corrupt JPEG"),
                "{e}"
            );
        }
        // The lenient decoder accepts the cut file: the reason for the strict one.
        assert!(image::load_from_memory(&bytes[..bytes.len() / 2]).is_ok());
    }

    #[test]
    fn raw_files_need_the_right_size() {
        let dir = std::env::temp_dir().join(format!("tg-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.yuyv");
        std::fs::write(&p, [16u8, 128, 235, 128]).unwrap();
        let spec = |w, h| {
            Some(RawSpec {
                width: w,
                height: h,
                format: None,
            })
        };
        let f = load(&p, spec(2, 1)).unwrap();
        assert_eq!(f.format, PixelFormat::Yuyv422);
        assert_eq!(f.to_rgb(), vec![0, 0, 0, 255, 255, 255]);
        assert!(matches!(
            load(&p, spec(4, 1)),
            Err(FileError::RawSize {
                expected: 8,
                got: 4,
                ..
            })
        ));
        assert!(matches!(load(&p, None), Err(FileError::RawNeedsSize(_))));
        let txt = dir.join("f.txt");
        std::fs::write(&txt, b"x").unwrap();
        assert!(matches!(load(&txt, None), Err(FileError::UnknownKind(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
