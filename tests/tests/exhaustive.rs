//! The per-pixel conversions on every possible input, against CRCs of OpenCV's output over the
//! same inputs (`tests/fixtures/exhaustive.json`; constructions described in its `doc` field).

use trajguide_core::preprocess::color::{rgb_to_hsv, yuv_to_rgb};
use trajguide_tests::json;

#[test]
fn rgb_to_hsv_matches_opencv_on_all_colours() {
    let want = json("exhaustive.json")["hsv_crc"].as_u64().unwrap() as u32;
    let mut h = crc32fast::Hasher::new();
    let mut row = Vec::with_capacity(4096 * 3);
    for r in 0..4096u32 {
        row.clear();
        for c in 0..4096u32 {
            let i = r * 4096 + c;
            row.extend_from_slice(&rgb_to_hsv([(i >> 16) as u8, (i >> 8) as u8, i as u8]));
        }
        h.update(&row);
    }
    assert_eq!(h.finalize(), want);
}

#[test]
fn yuyv_to_rgb_matches_opencv_on_all_triples() {
    let want = json("exhaustive.json")["yuyv_crc"].as_u64().unwrap() as u32;
    let mut h = crc32fast::Hasher::new();
    let mut row = Vec::with_capacity(8192 * 3);
    for r in 0..4096u32 {
        row.clear();
        for k in 0..4096u32 {
            let m = r * 4096 + k;
            let (y0, u, v) = ((m >> 16) as u8, (m >> 8) as u8, m as u8);
            row.extend_from_slice(&yuv_to_rgb(y0, u, v));
            row.extend_from_slice(&yuv_to_rgb(255 - y0, u, v));
        }
        h.update(&row);
    }
    assert_eq!(h.finalize(), want);
}
