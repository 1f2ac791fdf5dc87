//! Rendering speed of the simulated D415 camera at 640x480 (target: >= 50 frames/s on one core).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{SimConfig, World};

fn bench(c: &mut Criterion) {
    let world = World::new(Track::oval(2.0, 1.3), SimConfig::default());
    let mut buf = vec![0u8; 640 * 480 * 3];
    c.bench_function("sim_render_640x480", |b| {
        b.iter(|| {
            world.render(&mut buf, 7);
            black_box(buf[1000])
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
