//! The paper's MLP and CNN (exact architectures, weights from the Keras fixtures) on one 32x32
//! grid at 10 % density: fast and naive f32 engines. The peer is
//! `tools/scripts/bench_onnxruntime.py` on the same models; see BENCHMARKS.md.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::kernel::Kernel;
use trajguide_core::nn::{Model, fast, int8, naive};
use trajguide_core::preprocess::Grid;

fn int8_file(name: &str, f32_file: &[u8]) -> Vec<u8> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/nn");
    let bytes = std::fs::read(dir.join(format!("{name}.safetensors"))).expect("fixture");
    let source = trajguide_tools::model::safetensors::read(&bytes).unwrap();
    let layers = trajguide_tools::model::lower::lower(&source).unwrap();
    let calibration = trajguide_tests::dataset_grids("nn/data_small.csv");
    let q = trajguide_tools::model::quantize::quantize(&layers, f32_file, &calibration).unwrap();
    let settings = PreprocessSettings {
        grid_width: 32,
        grid_height: 32,
        blur: 5,
        threshold: 127,
        roi: None,
    };
    trajguide_tools::model::quantize::encode(&q, source.inputs, settings, "", "bench").unwrap()
}

fn model_file(name: &str) -> Vec<u8> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/nn");
    let bytes = std::fs::read(dir.join(format!("{name}.safetensors"))).expect("fixture");
    let source = trajguide_tools::model::safetensors::read(&bytes).unwrap();
    let layers = trajguide_tools::model::lower::lower(&source).unwrap();
    let settings = PreprocessSettings {
        grid_width: 32,
        grid_height: 32,
        blur: 5,
        threshold: 127,
        roi: None,
    };
    trajguide_tools::model::lower::encode(&layers, source.inputs, settings, "", "bench").unwrap()
}

fn grid() -> Grid {
    let mut g = Grid::new(32, 32);
    let mut s = 12345u32;
    for i in 0..1024 {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        g.set_bit(i, s.is_multiple_of(10));
    }
    g
}

fn bench(c: &mut Criterion) {
    let g = grid();
    for name in ["mlp", "cnn"] {
        let file = model_file(name);
        let model = Model::parse(&file).unwrap();
        let mut group = c.benchmark_group(format!("{name}_f32"));
        let mut fs = vec![0f32; fast::scratch_len(&model).unwrap()];
        let mut engine = fast::Engine::new(&model, &mut fs).unwrap();
        let mut out = [0f32; 2];
        group.bench_function("fast", |b| {
            b.iter(|| {
                engine.run(black_box(&g), &mut out).unwrap();
                black_box(out)
            })
        });
        let mut ns = vec![0f32; naive::scratch_len(&model)];
        group.sample_size(10);
        group.bench_function("naive", |b| {
            b.iter(|| {
                naive::run(&model, black_box(&g), &mut ns, &mut out).unwrap();
                black_box(out)
            })
        });
        group.finish();

        let qfile = int8_file(name, &file);
        let qm = Model::parse(&qfile).unwrap();
        let mut group = c.benchmark_group(format!("{name}_int8"));
        let mut qs = vec![0i32; int8::scratch_len(&qm).unwrap()];
        let mut qe = int8::Engine::new(&qm, &mut qs).unwrap();
        // "fast" is the kernel the engine picks here (`Kernel::best`); then each in turn.
        group.bench_function("fast", |b| {
            b.iter(|| {
                qe.run(black_box(&g), &mut out).unwrap();
                black_box(out)
            })
        });
        for kernel in Kernel::available().into_iter().flatten() {
            let mut qe = int8::Engine::new(&qm, &mut qs).unwrap().with_kernel(kernel);
            group.bench_function(format!("fast_{}", kernel.name()), |b| {
                b.iter(|| {
                    qe.run(black_box(&g), &mut out).unwrap();
                    black_box(out)
                })
            });
        }
        let mut qn = vec![0i8; int8::naive_scratch_len(&qm)];
        group.sample_size(10);
        group.bench_function("naive", |b| {
            b.iter(|| {
                int8::run_naive(&qm, black_box(&g), &mut qn, &mut out).unwrap();
                black_box(out)
            })
        });
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
