//! The fused preprocessing pass on a real 640x480 frame (the firmware fixture: RacingRobot frame
//! 172 upscaled 2x), as YUYV and as RGB, blur 5, the depth-2 `rr_line` tree, 32x32 grid.
//! The peer is `tools/scripts/bench_opencv.py` on the same frame; see BENCHMARKS.md.
//! `yuyv` and `rgb` are what `process` runs here (the AVX2 build of the row pass where the CPU
//! has it); `*_baseline` forbids that build, as a CPU without AVX2 would run (on such a CPU the
//! two are the same).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trajguide_core::{Config, Frame, PixelFormat, Preprocessor, TreeSet};

fn bench(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware/fixtures");
    let yuyv = std::fs::read(dir.join("frame_640x480.yuyv")).expect("fixture frame");
    let trees = TreeSet::from_json(&std::fs::read(dir.join("tree.json")).expect("tree")).unwrap();
    let rgb = trajguide_hal_linux::files::OwnedFrame {
        data: yuyv.clone(),
        width: 640,
        height: 480,
        format: PixelFormat::Yuyv422,
    }
    .to_rgb();
    let config = Config::new();
    let mut pre: Box<Preprocessor<640, 1>> = Box::default();
    let mut group = c.benchmark_group("preprocess_640x480");
    for (name, data, format) in [
        ("yuyv", &yuyv, PixelFormat::Yuyv422),
        ("rgb", &rgb, PixelFormat::Rgb888),
    ] {
        let frame = Frame::new(data, 640, 480, format).unwrap();
        for (suffix, avx2) in [("", true), ("_baseline", false)] {
            pre.set_avx2(avx2);
            group.bench_function(format!("{name}{suffix}"), |b| {
                b.iter(|| {
                    let out = pre
                        .process(black_box(&frame), trees.trees(), &config)
                        .unwrap();
                    black_box(out.grid(0).unwrap().count_ones())
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
