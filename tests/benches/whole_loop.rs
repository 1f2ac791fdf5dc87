//! The whole loop, frame to command bytes, one core: a 640x480 YUYV frame (the firmware
//! fixture) through `Guide::step` — preprocessing, the line rule, the shipped int8 MLP, the
//! control law and safety — into the Roboteq driver, whose command bytes go to the emulated
//! controller of `drive --motor none` (`Motor`). The frame is new every step, 30 fps of
//! simulated time. Besides criterion's estimate, the p50 and p99 of single steps are printed
//! (`loop p50 ... p99 ...`); BENCHMARKS.md has the figures.

use std::cell::RefCell;
use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use trajguide_core::control::RobotConfig;
use trajguide_core::guide::Guide;
use trajguide_core::hal::{Camera, Captured, ErrorKind, Instant};
use trajguide_core::nn::{Model, Network};
use trajguide_core::tree::Follow;
use trajguide_core::{Config, Frame, PixelFormat, TreeSet};
use trajguide_tools::network::Scratch;
use trajguide_tools::robot::NoEStop;
use trajguide_tools::robot::motor::Motor;
use trajguide_tools::robot::settings::MotorSettings;

/// The same frame, new at every poll.
struct Repeat<'a>(Frame<'a>);

impl Camera for Repeat<'_> {
    type Error = ErrorKind;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, ErrorKind> {
        Ok(Captured {
            frame: self.0,
            timestamp: now,
        })
    }
}

fn bench(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware/fixtures");
    let yuyv = std::fs::read(dir.join("frame_640x480.yuyv")).expect("fixture frame");
    let trees = TreeSet::from_json(&std::fs::read(dir.join("tree.json")).expect("tree")).unwrap();
    let bytes = trajguide_tools::assets::shipped_model("mlp").unwrap();
    let model = Model::parse(bytes).unwrap();
    let mut scratch = Scratch::for_model(&model).unwrap();
    let net: Network<'_, '_> = scratch.network(&model).unwrap();
    let mut guide: Box<Guide<_, 640, 1, 5>> = Box::new(Guide::new(
        Config::new(),
        trees,
        Follow::Index(0),
        net,
        RobotConfig::default(),
    ));
    let mut camera = Repeat(Frame::new(&yuyv, 640, 480, PixelFormat::Yuyv422).unwrap());
    let mut motor = Motor::open("none", true, &MotorSettings::default()).unwrap();
    motor.setup(&|| Instant(0)).unwrap();
    motor.take_written();
    let mut now = Instant(0);
    let mut step = move || {
        now = Instant(now.0 + 33_333);
        motor.tick(now);
        let r = guide.step(now, &mut camera, &mut motor, &mut NoEStop);
        let sent = motor.take_written();
        black_box((r.command, sent.len()))
    };
    // The line is in view: every step commands the wheels.
    for _ in 0..30 {
        step();
    }
    let (command, sent) = step();
    assert!(
        command.left_rpm != 0.0 && sent > 0,
        "the loop must drive: {command:?}, {sent} bytes"
    );

    let times: RefCell<Vec<Duration>> = RefCell::default();
    c.bench_function("whole_loop_640x480_yuyv_mlp_int8", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut times = times.borrow_mut();
            for _ in 0..iters {
                let t = std::time::Instant::now();
                step();
                let d = t.elapsed();
                total += d;
                times.push(d);
            }
            total
        })
    });
    let mut t = times.into_inner();
    t.sort();
    let at = |q: f64| t[((t.len() - 1) as f64 * q) as usize].as_secs_f64() * 1e3;
    println!(
        "loop p50 {:.3} ms, p99 {:.3} ms over {} steps",
        at(0.5),
        at(0.99),
        t.len()
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
