//! # trajguide-firmware
//!
//! Proof that `trajguide-core` needs neither `std` nor an allocator: this `#![no_std]
//! #![no_main]` binary defines its own `#[panic_handler]` and no global allocator, so it fails
//! to compile ("duplicate lang item `panic_impl`") if anything in the core's dependency tree
//! links `std`, and fails to link if anything uses `alloc`.
//!
//! It runs on the Linux host (C start files and libc's `write`/`exit` only, nothing from Rust's
//! std): it preprocesses an embedded 640x480 YUYV frame with static buffers, compares the grid
//! with OpenCV's golden grid for the same frame, runs the paper's int8 MLP and CNN on that grid
//! and compares them with the f32 reference outputs, reports the stack it used (by painting the
//! unused stack before each call and finding the deepest overwritten byte afterwards),
//! and exits non-zero on any mismatch.
//!
//! Build and run: `cargo run --release --manifest-path tests/firmware/Cargo.toml`.
#![no_std]
#![no_main]

use core::fmt::Write;
use core::panic::PanicInfo;

use trajguide_core::{Config, Frame, PixelFormat, Preprocessor, TreeSet};

const WIDTH: usize = 640;
const HEIGHT: usize = 480;
/// The preprocessor's rows: three of the 640x480 frame's 20-pixel grid cells and the 5x5
/// blur's border of 2 on each side, so the frame is processed in 11 strips.
const ROW: usize = 64;
/// The whole loop's RAM (guide, parsed model, scratch and a step's stack) may not exceed 24 KB.
const WHOLE_LOOP_BUDGET: usize = 24 * 1024;
static FRAME: &[u8; WIDTH * HEIGHT * 2] = include_bytes!("../fixtures/frame_640x480.yuyv");
static TREE: &[u8] = include_bytes!("../fixtures/tree.json");
static EXPECTED_GRID: &[u8; 1024] = include_bytes!("../fixtures/expected_grid.txt");
static EXPECTED_LINE_PIXELS: &str = include_str!("../fixtures/expected_line_pixels.txt");
/// The paper's MLP and CNN, int8, converted by `trajguide convert --precision i8` from the Keras
/// fixtures (see fixtures/README.md), and the f32 naive engine's outputs on this frame's grid.
static MLP: &[u8] = include_bytes!("../fixtures/mlp_i8.tgm");
static CNN: &[u8] = include_bytes!("../fixtures/cnn_i8.tgm");
static EXPECTED_MLP: &str = include_str!("../fixtures/expected_mlp.txt");
static EXPECTED_CNN: &str = include_str!("../fixtures/expected_cnn.txt");
/// int8 outputs may differ from f32 by this much on one frame.
const TOLERANCE: f32 = 0.02;

/// Scratch of the int8 engines (the paper's CNN needs 2,016 values, the MLP 900).
static mut NN_SCRATCH: [i32; 2048] = [0; 2048];
static mut GRID: Option<trajguide_core::Grid> = None;

/// The preprocessor lives in static memory: 64-pixel rows, one colour, blur up to 5x5.
static mut PRE: Preprocessor<ROW, 1, 5> = Preprocessor::new();

#[link(name = "c")]
unsafe extern "C" {
    fn write(fd: i32, buf: *const u8, count: usize) -> isize;
    fn exit(code: i32) -> !;
}

fn print(s: &str) {
    // SAFETY: `s` is a valid buffer of `s.len()` bytes for the duration of the call.
    unsafe {
        write(1, s.as_ptr(), s.len());
    }
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    let mut msg: heapless::String<256> = heapless::String::new();
    let _ = writeln!(msg, "firmware: panic: {}", info.message());
    print(&msg);
    // SAFETY: plain libc exit.
    unsafe { exit(101) }
}

const PAINT: usize = 128 * 1024;
const MARGIN: usize = 256;
const COLOUR: u8 = 0xCD;

/// Roughly the stack pointer of the caller: the address of a local of this small non-inlined
/// function, whose frame sits just below the caller's.
#[inline(never)]
fn stack_pointer() -> usize {
    let marker = 0u8;
    core::hint::black_box(&marker) as *const u8 as usize
}

/// Touches `PAINT` bytes of stack below the caller so the kernel maps those pages.
#[inline(never)]
fn grow_stack() {
    let mut area = [0u8; PAINT + 4096];
    core::hint::black_box(&mut area);
}

/// Fills the `PAINT` bytes below `MARGIN` under this function's own frame with `COLOUR`, and
/// returns the lowest painted address.
#[inline(never)]
fn paint() -> usize {
    let hi = stack_pointer() - MARGIN;
    let lo = hi - PAINT;
    for a in lo..hi {
        // SAFETY: `grow_stack` mapped these pages; they lie in the unused part of the stack
        // below every live frame.
        unsafe { core::ptr::write_volatile(a as *mut u8, COLOUR) };
    }
    lo
}

/// The lowest address at or above `lo` that no longer holds `COLOUR`.
#[inline(never)]
fn deepest(lo: usize) -> usize {
    let mut a = lo;
    // SAFETY: reads the region `paint` wrote.
    while a < lo + PAINT && unsafe { core::ptr::read_volatile(a as *const u8) } == COLOUR {
        a += 1;
    }
    a
}

#[inline(never)]
fn parse_tree() -> Result<TreeSet, trajguide_core::TreeError> {
    TreeSet::from_json(TREE)
}

/// Runs the pipeline on the embedded frame, with the AVX2 build of the row pass allowed (where
/// the CPU has it) or not; returns (matching cells, line pixels).
#[inline(never)]
fn preprocess(
    trees: &TreeSet,
    avx2: bool,
) -> Result<(usize, u32), trajguide_core::PreprocessError> {
    // SAFETY: single-threaded program; the only reference to PRE. (`&raw mut` then a deref is
    // the 2024-edition way to borrow a `static mut`; clippy's suggestion would not compile.)
    #[allow(clippy::deref_addrof)]
    let pre = unsafe { &mut *(&raw mut PRE) };
    pre.set_avx2(avx2);
    let frame = match Frame::new(FRAME, WIDTH, HEIGHT, PixelFormat::Yuyv422) {
        Ok(f) => f,
        Err(_) => return Ok((0, 0)),
    };
    let out = pre.process(&frame, trees.trees(), &Config::new())?;
    let Some(grid) = out.grid(0) else {
        return Ok((0, 0));
    };
    // SAFETY: single-threaded; the only reference to GRID.
    #[allow(clippy::deref_addrof)]
    let slot = unsafe { &mut *(&raw mut GRID) };
    *slot = Some(*grid);
    let matching = grid
        .iter()
        .zip(EXPECTED_GRID.iter())
        .filter(|&(bit, &want)| bit == (want == b'1'))
        .count();
    Ok((matching, out.line_pixels(0)))
}

/// The line pixels of OpenCV's mask of the embedded frame.
fn want_line() -> u32 {
    EXPECTED_LINE_PIXELS.trim().parse().unwrap_or(u32::MAX)
}

/// Whether the preprocessor runs its AVX2 build here.
fn runs_avx2() -> bool {
    // SAFETY: single-threaded; a shared look at PRE while nothing borrows it.
    #[allow(clippy::deref_addrof)]
    let pre = unsafe { &*(&raw const PRE) };
    pre.runs_avx2()
}

/// Runs one int8 model on the preprocessed grid; returns its outputs or a short error.
#[inline(never)]
fn infer(file: &'static [u8]) -> Result<[f32; 2], &'static str> {
    use trajguide_core::nn::{Model, int8};
    let model = Model::parse(file).map_err(|_| "model file rejected")?;
    model
        .check_preprocess(&Config::new())
        .map_err(|_| "model preprocessing differs from the pipeline")?;
    // SAFETY: single-threaded; the only references to these statics.
    #[allow(clippy::deref_addrof)]
    let (scratch, grid) = unsafe { (&mut *(&raw mut NN_SCRATCH), &*(&raw const GRID)) };
    let grid = grid.as_ref().ok_or("no grid")?;
    let mut engine = int8::Engine::new(&model, scratch).map_err(|_| "scratch too small")?;
    let mut out = [0f32; 2];
    engine.run(grid, &mut out).map_err(|_| "inference failed")?;
    Ok(out)
}

/// The embedded frame as a camera that delivers it once.
struct OnceCamera(bool);

impl trajguide_core::hal::Camera for OnceCamera {
    type Error = trajguide_core::hal::ErrorKind;
    fn poll_frame(
        &mut self,
        _now: trajguide_core::hal::Instant,
    ) -> nb::Result<trajguide_core::hal::Captured<'_>, Self::Error> {
        if core::mem::replace(&mut self.0, false) {
            let frame = Frame::new(FRAME, WIDTH, HEIGHT, PixelFormat::Yuyv422)
                .map_err(|_| nb::Error::Other(trajguide_core::hal::ErrorKind::Protocol))?;
            Ok(trajguide_core::hal::Captured {
                frame,
                timestamp: trajguide_core::hal::Instant(0),
            })
        } else {
            Err(nb::Error::WouldBlock)
        }
    }
}

/// A drive that remembers the last command.
struct LastCommand(trajguide_core::hal::WheelSpeeds);

impl trajguide_core::hal::Drive for LastCommand {
    type Error = trajguide_core::hal::ErrorKind;
    fn set_wheels(
        &mut self,
        s: trajguide_core::hal::WheelSpeeds,
        _now: trajguide_core::hal::Instant,
    ) -> Result<(), Self::Error> {
        self.0 = s;
        Ok(())
    }
    fn stop(&mut self, _now: trajguide_core::hal::Instant) -> Result<(), Self::Error> {
        self.0 = trajguide_core::hal::WheelSpeeds::ZERO;
        Ok(())
    }
}

/// An e-stop that is never pressed.
struct Released;

impl embedded_hal::digital::ErrorType for Released {
    type Error = core::convert::Infallible;
}

impl embedded_hal::digital::InputPin for Released {
    fn is_high(&mut self) -> Result<bool, Self::Error> {
        Ok(false)
    }
    fn is_low(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}

type StaticGuide =
    trajguide_core::guide::Guide<trajguide_core::nn::Network<'static, 'static>, ROW, 1, 5>;

/// The whole loop's state, placed statically as a firmware would: the parsed MLP and the guide
/// (its preprocessor, trees, network engine, shaper and safety). The engine's scratch is
/// `NN_SCRATCH`, of which the MLP uses `MLP_SCRATCH` values.
static mut MODEL: Option<trajguide_core::nn::Model<'static>> = None;
static mut GUIDE: Option<StaticGuide> = None;
static mut MLP_SCRATCH: usize = 0;

/// Parses the MLP and builds the guide into its statics (start-up, not measured with the step).
#[inline(never)]
fn guide_setup(trees: &TreeSet) -> Result<(), &'static str> {
    use trajguide_core::guide::{Guide, Network};
    use trajguide_core::nn::{Model, int8};
    let model = Model::parse(MLP).map_err(|_| "model file rejected")?;
    // SAFETY: single-threaded, and the other tests are done with NN_SCRATCH; these are the only
    // references to MODEL, NN_SCRATCH, MLP_SCRATCH and GUIDE from here on.
    #[allow(clippy::deref_addrof)]
    unsafe {
        *(&raw mut MLP_SCRATCH) = int8::scratch_len(&model).map_err(|_| "no int8 plan")?;
        let model: &'static Model<'static> = (*(&raw mut MODEL)).insert(model);
        let scratch = &mut *(&raw mut NN_SCRATCH);
        let engine = int8::Engine::new(model, scratch).map_err(|_| "scratch too small")?;
        *(&raw mut GUIDE) = Some(Guide::new(
            Config::new(),
            trees.clone(),
            trajguide_core::tree::Follow::Index(0),
            Network::Int8(engine),
            trajguide_core::control::RobotConfig::default(),
        ));
    }
    Ok(())
}

/// One `Guide::step` — the same call the simulator and the robot make — on the static guide.
#[inline(never)]
fn guide_step(now_us: u64) -> Result<trajguide_core::hal::WheelSpeeds, &'static str> {
    // SAFETY: single-threaded; `guide_setup` is done, and this is the only reference to GUIDE.
    #[allow(clippy::deref_addrof)]
    let guide = unsafe { (*(&raw mut GUIDE)).as_mut() }.ok_or("no guide")?;
    let (mut cam, mut drive) = (
        OnceCamera(true),
        LastCommand(trajguide_core::hal::WheelSpeeds::ZERO),
    );
    let report = guide.step(
        trajguide_core::hal::Instant(now_us),
        &mut cam,
        &mut drive,
        &mut Released,
    );
    if report.direction.is_none() {
        return Err("no steering direction");
    }
    Ok(drive.0)
}

fn expected(text: &str) -> [f32; 2] {
    let mut it = text
        .trim()
        .split(',')
        .map(|v| v.trim().parse::<f32>().unwrap_or(f32::NAN));
    [it.next().unwrap_or(f32::NAN), it.next().unwrap_or(f32::NAN)]
}

#[unsafe(no_mangle)]
pub extern "C" fn main(_argc: i32, _argv: *const *const u8) -> i32 {
    let mut out: heapless::String<512> = heapless::String::new();
    grow_stack();
    let lo = paint();
    let base = stack_pointer();
    let trees = match parse_tree() {
        Ok(t) => t,
        Err(e) => {
            let _ = writeln!(out, "firmware: tree: {e}");
            print(&out);
            return 2;
        }
    };
    let parse_stack = base - deepest(lo);
    let lo = paint();
    let base = stack_pointer();
    let result = preprocess(&trees, false);
    let baseline_stack = base - deepest(lo);
    let baseline_ok = result.as_ref().ok() == Some(&(1024, want_line()));
    let lo = paint();
    let base = stack_pointer();
    let result = preprocess(&trees, true);
    let run_stack = base - deepest(lo);
    let want_line = want_line();
    let code = match result {
        Ok((matching, line)) => {
            let ok = matching == 1024 && line == want_line && baseline_ok;
            let _ = writeln!(
                out,
                "firmware: 640x480 YUYV -> 32x32: {matching}/1024 cells match OpenCV, \
                 line pixels {line} (OpenCV {want_line}), baseline build {}: {}",
                if baseline_ok { "the same" } else { "MISMATCH" },
                if ok { "OK" } else { "MISMATCH" }
            );
            if ok { 0 } else { 1 }
        }
        Err(e) => {
            let _ = writeln!(out, "firmware: preprocess: {e}");
            3
        }
    };
    let _ = writeln!(
        out,
        "firmware: stack used: tree JSON parse {parse_stack} B, preprocess 640x480 {run_stack} B \
         ({}; baseline build {baseline_stack} B); preprocessor state {} B (static)",
        if runs_avx2() {
            "AVX2 build"
        } else {
            "no AVX2 here"
        },
        core::mem::size_of::<Preprocessor<ROW, 1, 5>>()
    );
    print(&out);
    let mut code = code;
    for (name, file, want) in [("MLP", MLP, EXPECTED_MLP), ("CNN", CNN, EXPECTED_CNN)] {
        let mut line: heapless::String<256> = heapless::String::new();
        let lo = paint();
        let base = stack_pointer();
        let result = infer(file);
        let stack = base - deepest(lo);
        let want = expected(want);
        match result {
            Ok(y) => {
                let ok = (y[0] - want[0]).abs() <= TOLERANCE && (y[1] - want[1]).abs() <= TOLERANCE;
                let _ = writeln!(
                    line,
                    "firmware: int8 {name}: ({:.4}, {:.4}), f32 reference ({:.4}, {:.4}): {}; stack {stack} B, model {} B",
                    y[0],
                    y[1],
                    want[0],
                    want[1],
                    if ok { "OK" } else { "MISMATCH" },
                    file.len()
                );
                if !ok {
                    code = 4;
                }
            }
            Err(e) => {
                let _ = writeln!(line, "firmware: int8 {name}: {e}");
                code = 5;
            }
        }
        print(&line);
    }
    let mut line: heapless::String<256> = heapless::String::new();
    let lo = paint();
    let base = stack_pointer();
    let setup = guide_setup(&trees);
    let setup_stack = base - deepest(lo);
    let result = setup.and_then(|()| {
        // A first step, then the one measured 100 ms later: the shaper lets the wheels
        // accelerate by 12 RPM at most.
        guide_step(0)?;
        let lo = paint();
        let base = stack_pointer();
        let w = guide_step(100_000)?;
        Ok((w, base - deepest(lo)))
    });
    match result {
        // The MLP steers this frame to (0.32, -0.72): a right turn, so left > right.
        Ok((w, stack)) if w.left_rpm > w.right_rpm && w.left_rpm > 0.0 => {
            // SAFETY: single-threaded; a copy of a value `guide_setup` wrote.
            #[allow(clippy::deref_addrof)]
            let scratch = unsafe { *(&raw const MLP_SCRATCH) } * 4;
            let state = size_of::<Option<StaticGuide>>();
            let model = size_of::<Option<trajguide_core::nn::Model<'static>>>();
            let _ = writeln!(
                line,
                "firmware: Guide::step with the int8 MLP: wheels {:.2} / {:.2} RPM (right turn): OK; \
                 whole loop {} B = guide {state} B + parsed model {model} B + MLP scratch {scratch} B \
                 (static) + step stack {stack} B; building the guide took {setup_stack} B of stack",
                w.left_rpm,
                w.right_rpm,
                state + model + scratch + stack
            );
            // Issue 17's budget for the whole loop: a change that outgrows it fails CI.
            if state + model + scratch + stack > WHOLE_LOOP_BUDGET {
                let _ = writeln!(
                    line,
                    "firmware: the whole loop exceeds its budget of {WHOLE_LOOP_BUDGET} B"
                );
                code = 8;
            }
        }
        Ok((w, _)) => {
            let _ = writeln!(line, "firmware: Guide::step: unexpected wheels {w:?}");
            code = 6;
        }
        Err(e) => {
            let _ = writeln!(line, "firmware: Guide::step: {e}");
            code = 7;
        }
    }
    print(&line);
    code
}
