//! `sim --animation` (and so `demo`'s run.gif): an animated GIF of the run with the camera
//! view, the grid and the top view side by side.

mod common;

use image::AnimationDecoder;

use common::{assert_one_error_line, scratch, trajguide};

#[test]
fn sim_writes_an_animation_of_the_run() {
    let d = scratch("animation");
    let o = trajguide(&["sim", "--seconds", "12", "--animation", "run.gif"], &d);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let file = std::fs::File::open(d.join("run.gif")).unwrap();
    let gif = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).unwrap();
    let frames = gif.into_frames().collect_frames().unwrap();
    // 12 s at 6 fps, one animation frame every third camera frame.
    assert!((24..=25).contains(&frames.len()), "{} frames", frames.len());
    let (first, last) = (frames[0].buffer(), frames[frames.len() - 1].buffer());
    assert_eq!(first.dimensions(), last.dimensions());
    let (w, h) = first.dimensions();
    assert!(w > 3 * h && h >= 150, "{w}x{h}: three panels side by side");
    // 0.5 s of simulated time per frame, played 5x faster.
    assert_eq!(frames[0].delay().numer_denom_ms(), (100, 1));
    // Every panel shows something, and the robot moved: the frames differ.
    let column_spread = |img: &image::RgbaImage, x0: u32, x1: u32| {
        let lum: Vec<f32> = (0..h)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .map(|(x, y)| {
                img.get_pixel(x, y).0[..3]
                    .iter()
                    .map(|&c| c as f32)
                    .sum::<f32>()
            })
            .collect();
        let mean = lum.iter().sum::<f32>() / lum.len() as f32;
        (lum.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / lum.len() as f32).sqrt()
    };
    for third in 0..3 {
        let s = column_spread(first, third * w / 3, (third + 1) * w / 3);
        assert!(s > 10.0, "panel {third} looks blank (spread {s})");
    }
    let changed = first
        .pixels()
        .zip(last.pixels())
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed > (w * h / 20) as usize,
        "only {changed} pixels changed"
    );
}

#[test]
fn an_animation_onto_a_directory_is_one_error_line() {
    let d = scratch("animation-bad");
    std::fs::create_dir_all(d.join("out.gif")).unwrap();
    assert_one_error_line(&[(&["sim", "--animation", "out.gif"], "out.gif")], &d);
}
