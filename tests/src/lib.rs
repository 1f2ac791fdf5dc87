//! Shared helpers of the workspace's integration tests: reading the OpenCV golden fixtures that
//! `tools/scripts/golden.py` generates into `tests/fixtures/`.

use std::path::PathBuf;

use serde_json::Value;
use trajguide_core::preprocess::{Blur, Config, Roi};
use trajguide_core::{PixelFormat, Tree, TreeSet};
use trajguide_hal_linux::files::{self, OwnedFrame, RawSpec};

/// `tests/fixtures/`.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Parses a fixture JSON file.
pub fn json(name: &str) -> Value {
    let p = fixtures().join(name);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The first tree of a fixture tree file.
pub fn tree(name: &str) -> Tree {
    let p = fixtures().join(name);
    let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let set = TreeSet::from_json(&bytes).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    set.trees()[0].clone()
}

/// One golden case of `golden.json`.
pub struct Case {
    /// Case name.
    pub name: String,
    /// The input frame.
    pub frame: OwnedFrame,
    /// The colour tree.
    pub tree: Tree,
    /// Settings.
    pub config: Config,
    /// OpenCV's line-pixel count.
    pub line_pixels: u32,
    /// OpenCV's grid, row-major 0/1.
    pub grid_bits: Vec<bool>,
    /// OpenCV's 8-bit downsampled mask.
    pub small: Vec<u8>,
    /// CRC-32 of OpenCV's rgb, blur, hsv and mask stages.
    pub crc: [u32; 4],
}

fn uint(v: &Value, key: &str) -> usize {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("`{key}` missing in {v}")) as usize
}

/// Every case of `golden.json`.
pub fn golden_cases() -> Vec<Case> {
    let doc = json("golden.json");
    let cases = doc["cases"].as_array().expect("cases");
    cases.iter().map(case).collect()
}

fn case(v: &Value) -> Case {
    let format = match v["format"].as_str() {
        Some("rgb") => PixelFormat::Rgb888,
        Some("bgr") => PixelFormat::Bgr888,
        Some("yuyv") => PixelFormat::Yuyv422,
        other => panic!("format {other:?}"),
    };
    let path = fixtures().join(v["frame"].as_str().expect("frame"));
    let (width, height) = (uint(v, "width"), uint(v, "height"));
    let raw = (format != PixelFormat::Rgb888).then_some(RawSpec {
        width,
        height,
        format: Some(format),
    });
    let frame = files::load(&path, raw).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((frame.width, frame.height), (width, height), "{path:?}");
    let grid = v["grid"].as_array().expect("grid");
    let roi = v["roi"].as_array().map(|r| {
        let n = |i: usize| r[i].as_u64().expect("roi") as usize;
        Roi {
            x: n(0),
            y: n(1),
            width: n(2),
            height: n(3),
        }
    });
    let config = Config::new()
        .with_blur(Blur::from_size(uint(v, "blur")).expect("blur size"))
        .with_threshold(uint(v, "threshold") as u8)
        .with_grid(
            grid[0].as_u64().expect("gw") as usize,
            grid[1].as_u64().expect("gh") as usize,
        )
        .with_roi(roi);
    let crc = &v["crc"];
    Case {
        name: v["name"].as_str().expect("name").to_owned(),
        frame,
        tree: tree(v["tree"].as_str().expect("tree")),
        config,
        line_pixels: uint(v, "line_pixels") as u32,
        grid_bits: v["grid_bits"]
            .as_str()
            .expect("grid_bits")
            .bytes()
            .map(|b| b == b'1')
            .collect(),
        small: v["small"]
            .as_array()
            .expect("small")
            .iter()
            .map(|x| x.as_u64().expect("small value") as u8)
            .collect(),
        crc: ["rgb", "blur", "hsv", "mask"].map(|k| crc[k].as_u64().expect("crc") as u32),
    }
}

/// CRC-32 (IEEE, as zlib) of bytes.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// The grids of a dataset CSV (`p0..p1023,...` header), in row order.
pub fn dataset_grids(name: &str) -> Vec<trajguide_core::preprocess::Grid> {
    let text = std::fs::read_to_string(fixtures().join(name)).expect("dataset");
    text.lines()
        .skip(1)
        .filter(|l| !l.is_empty())
        .map(|l| {
            let mut g = trajguide_core::preprocess::Grid::new(32, 32);
            for (i, v) in l.split(',').take(1024).enumerate() {
                g.set_bit(i, v.trim() == "1");
            }
            g
        })
        .collect()
}
