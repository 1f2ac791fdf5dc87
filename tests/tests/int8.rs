//! int8 inference: the paper's nets quantised with calibration rows stay within 0.01 (mean
//! absolute output difference) of f32 on held-out rows, and the fast int8 engine is
//! bit-identical to the naive one.

use proptest::prelude::*;
use trajguide_core::nn::format::PreprocessSettings;
use trajguide_core::nn::kernel::Kernel;
use trajguide_core::nn::{Model, int8, naive};
use trajguide_core::preprocess::Grid;
use trajguide_tests::{dataset_grids, fixtures, json};
use trajguide_tools::model::{lower, quantize, safetensors};

const SETTINGS: PreprocessSettings = PreprocessSettings {
    grid_width: 32,
    grid_height: 32,
    blur: 5,
    threshold: 127,
    roi: None,
};

fn models(name: &str, calibration: &[Grid]) -> (Vec<u8>, Vec<u8>) {
    let bytes = std::fs::read(fixtures().join(format!("nn/{name}.safetensors"))).unwrap();
    let source = safetensors::read(&bytes).unwrap();
    let layers = lower::lower(&source).unwrap();
    let f32_file = lower::encode(&layers, source.inputs, SETTINGS, "", "test").unwrap();
    let q = quantize::quantize(&layers, &f32_file, calibration).unwrap();
    let i8_file = quantize::encode(&q, source.inputs, SETTINGS, "", "test").unwrap();
    (f32_file, i8_file)
}

fn check(name: &str) {
    let rows = dataset_grids("nn/data_small.csv");
    assert!(rows.len() >= 150);
    let (calibration, held_out) = rows.split_at(rows.len() * 3 / 4);
    let (f, q) = models(name, calibration);
    let (fm, qm) = (Model::parse(&f).unwrap(), Model::parse(&q).unwrap());
    assert!(qm.is_int8());
    let mut fs = vec![0f32; naive::scratch_len(&fm)];
    let mut ns = vec![0i8; int8::naive_scratch_len(&qm)];
    let kernels: Vec<Kernel> = Kernel::available().into_iter().flatten().collect();
    let mut scratch: Vec<Vec<i32>> = kernels
        .iter()
        .map(|_| vec![0i32; int8::scratch_len(&qm).unwrap()])
        .collect();
    let mut engines: Vec<int8::Engine> = scratch
        .iter_mut()
        .zip(&kernels)
        .map(|(s, &k)| int8::Engine::new(&qm, s).unwrap().with_kernel(k))
        .collect();
    let (mut total, mut count) = (0f64, 0usize);
    let mut grids: Vec<Grid> = held_out.to_vec();
    for x in json("nn/reference.json")["inputs"].as_array().unwrap() {
        let mut g = Grid::new(32, 32);
        for (i, c) in x.as_str().unwrap().bytes().enumerate() {
            g.set_bit(i, c == b'1');
        }
        grids.push(g);
    }
    for (k, g) in grids.iter().enumerate() {
        let (mut a, mut b, mut c) = ([0f32; 2], [0f32; 2], [0f32; 2]);
        naive::run(&fm, g, &mut fs, &mut a).unwrap();
        int8::run_naive(&qm, g, &mut ns, &mut b).unwrap();
        for engine in &mut engines {
            engine.run(g, &mut c).unwrap();
            assert_eq!(
                b,
                c,
                "{name}: fast int8 ({}) differs from naive int8 on grid {k}",
                engine.kernel().name()
            );
        }
        if k < held_out.len() {
            total += ((a[0] - b[0]).abs() + (a[1] - b[1]).abs()) as f64;
            count += 2;
        }
    }
    let mean = total / count as f64;
    assert!(
        mean <= 0.01,
        "{name}: mean |int8 - f32| = {mean} on {} held-out rows",
        held_out.len()
    );
    eprintln!(
        "{name}: mean |int8 - f32| = {mean:.5} on {} held-out rows",
        held_out.len()
    );
}

#[test]
fn mlp_int8_is_close_to_f32_and_fast_equals_naive() {
    check("mlp");
}

#[test]
fn cnn_int8_is_close_to_f32_and_fast_equals_naive() {
    check("cnn");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    /// Random grids through the quantised CNN (the pattern head and the streamed rows).
    #[test]
    fn fast_int8_equals_naive_on_random_grids(seed in any::<u64>(), density in 0u64..=100) {
        use std::sync::OnceLock;
        static MODEL: OnceLock<Vec<u8>> = OnceLock::new();
        let file = MODEL.get_or_init(|| {
            let rows = dataset_grids("nn/data_small.csv");
            models("cnn", &rows[..60]).1
        });
        let m = Model::parse(file).unwrap();
        let mut g = Grid::new(32, 32);
        let mut s = seed | 1;
        for i in 0..1024 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            g.set_bit(i, s % 100 < density);
        }
        let mut ns = vec![0i8; int8::naive_scratch_len(&m)];
        let mut es = vec![0i32; int8::scratch_len(&m).unwrap()];
        let (mut b, mut c) = ([0f32; 2], [0f32; 2]);
        int8::run_naive(&m, &g, &mut ns, &mut b).unwrap();
        for kernel in Kernel::available().into_iter().flatten() {
            int8::Engine::new(&m, &mut es).unwrap().with_kernel(kernel).run(&g, &mut c).unwrap();
            prop_assert_eq!(b, c, "{}", kernel.name());
        }
    }
}
