//! Property tests: the fused streaming pass equals the stage-by-stage reference on random frames,
//! sizes, formats, regions, blur kernels, trees, grids and thresholds.

use proptest::prelude::*;
use trajguide_core::preprocess::{Blur, Config, Roi};
use trajguide_core::tree::{Channel, Node};
use trajguide_core::{Frame, Grid, PixelFormat, PreprocessError, Preprocessor, Tree};
use trajguide_tools::stages;

/// A random tree: a full binary tree of the given depth with random splits and leaves.
fn tree_strategy() -> impl Strategy<Value = Tree> {
    (
        0usize..=4,
        prop::collection::vec((0u8..3, any::<u8>(), any::<bool>()), 31),
    )
        .prop_map(|(depth, params)| {
            let splits = (1usize << depth) - 1;
            let total = 2 * splits + 1;
            let nodes: Vec<Node> = (0..total)
                .map(|i| {
                    let (ch, le, line) = params[i % params.len()];
                    if i < splits {
                        let channel = [Channel::H, Channel::S, Channel::V][ch as usize];
                        // Hue lives in 0..=179: keep its thresholds inside so splits matter.
                        let le = if channel == Channel::H { le % 180 } else { le };
                        Node::Split {
                            channel,
                            le,
                            left: (2 * i + 1) as u8,
                            right: (2 * i + 2) as u8,
                        }
                    } else {
                        Node::Leaf(line)
                    }
                })
                .collect();
            Tree::new("random", &nodes).expect("a full binary tree is valid")
        })
}

/// Frame bytes: either noise, or a coarse random pattern enlarged (so masks have regions and
/// cells take every value between 0 and 255).
fn pixels(len: usize, width_bytes: usize, seed: u64, coarse: bool) -> Vec<u8> {
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s as u8
    };
    if !coarse {
        return (0..len).map(|_| next()).collect();
    }
    let palette: Vec<u8> = (0..64 * 64).map(|_| next()).collect();
    (0..len)
        .map(|i| {
            let (y, x) = (i / width_bytes, i % width_bytes);
            palette[((y / 7) % 64) * 64 + (x / 9) % 64]
        })
        .collect()
}

#[derive(Debug, Clone)]
struct Setup {
    width: usize,
    height: usize,
    format: PixelFormat,
    seed: u64,
    coarse: bool,
    blur: Blur,
    threshold: u8,
    grid: (usize, usize),
    roi: Option<(usize, usize, usize, usize)>,
}

fn setup_strategy() -> impl Strategy<Value = Setup> {
    (
        (8usize..=160, 8usize..=100),
        prop_oneof![
            Just(PixelFormat::Rgb888),
            Just(PixelFormat::Bgr888),
            Just(PixelFormat::Yuyv422)
        ],
        any::<u64>(),
        any::<bool>(),
        prop_oneof![
            Just(Blur::None),
            Just(Blur::K3),
            Just(Blur::K5),
            Just(Blur::K7)
        ],
        any::<u8>(),
        (1usize..=40, 1usize..=40),
        prop::option::of((0.0f64..0.5, 0.0f64..0.5, 0.3f64..=1.0, 0.3f64..=1.0)),
    )
        .prop_map(
            |((w, h), format, seed, coarse, blur, threshold, grid, roi)| {
                let width = if format == PixelFormat::Yuyv422 {
                    w & !1
                } else {
                    w
                };
                let roi = roi.map(|(fx, fy, fw, fh)| {
                    let x = (fx * width as f64) as usize;
                    let y = (fy * h as f64) as usize;
                    let rw = (((width - x) as f64 * fw) as usize).max(8);
                    let rh = (((h - y) as f64 * fh) as usize).max(8);
                    (x.min(width - rw), y.min(h - rh), rw, rh)
                });
                let (rw, rh) = roi.map_or((width, h), |r| (r.2, r.3));
                Setup {
                    width,
                    height: h,
                    format,
                    seed,
                    coarse,
                    blur,
                    threshold,
                    grid: (grid.0.min(rw), grid.1.min(rh)),
                    roi,
                }
            },
        )
}

fn config(s: &Setup) -> Config {
    Config::new()
        .with_blur(s.blur)
        .with_threshold(s.threshold)
        .with_grid(s.grid.0, s.grid.1)
        .with_roi(s.roi.map(|(x, y, width, height)| Roi {
            x,
            y,
            width,
            height,
        }))
}

/// The setup's frame bytes, settings, and the stage-by-stage reference's grid and line pixels.
fn reference(s: &Setup, tree: &Tree) -> (Vec<u8>, Config, Grid, u32) {
    let row = s.width * s.format.bytes_per_pixel();
    let data = pixels(row * s.height, row, s.seed, s.coarse);
    let frame = Frame::new(&data, s.width, s.height, s.format).unwrap();
    let cfg = config(s);
    let want = stages::run(&frame, tree, &cfg);
    let line = want.mask.data.iter().filter(|&&m| m == 255).count() as u32;
    (data, cfg, want.grid, line)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn fused_equals_reference(s in setup_strategy(), tree in tree_strategy()) {
        let (data, cfg, want, line) = reference(&s, &tree);
        let frame = Frame::new(&data, s.width, s.height, s.format).unwrap();
        // The baseline build of the row pass, and the AVX2 one where this CPU has it.
        let mut pre: Box<Preprocessor<160, 1>> = Box::default();
        for avx2 in [false, true] {
            pre.set_avx2(avx2);
            if avx2 && !pre.runs_avx2() {
                continue;
            }
            let out = pre.process(&frame, std::slice::from_ref(&tree), &cfg).unwrap();
            prop_assert_eq!(out.line_pixels(0), line, "avx2 {}", avx2);
            prop_assert_eq!(out.grid(0).unwrap(), &want, "avx2 {}", avx2);
        }
    }

    /// A preprocessor with rows narrower than the region works in strips of whole cells, and
    /// its grid is still the reference's bit for bit; it refuses only a cell that does not fit.
    #[test]
    fn strips_equal_reference(s in setup_strategy(), tree in tree_strategy()) {
        let (data, cfg, want, line) = reference(&s, &tree);
        let frame = Frame::new(&data, s.width, s.height, s.format).unwrap();
        let region = s.roi.map_or(s.width, |r| r.2);
        // A cell reads at most ceil(region / grid) + 1 pixels (two fractional edges).
        let cell = region.div_ceil(s.grid.0) + 1 + 2 * s.blur.radius();
        let mut narrow: Box<Preprocessor<12, 1>> = Box::default();
        let mut mid: Box<Preprocessor<40, 1>> = Box::default();
        let outs = [
            (12, narrow.process(&frame, std::slice::from_ref(&tree), &cfg).map(|o| (*o.grid(0).unwrap(), o.line_pixels(0)))),
            (40, mid.process(&frame, std::slice::from_ref(&tree), &cfg).map(|o| (*o.grid(0).unwrap(), o.line_pixels(0)))),
        ];
        for (capacity, out) in outs {
            match out {
                Ok((grid, pixels)) => {
                    prop_assert_eq!(&grid, &want, "rows of {}", capacity);
                    prop_assert_eq!(pixels, line, "rows of {}", capacity);
                }
                Err(e) => {
                    prop_assert!(matches!(e, PreprocessError::TooWide { .. }), "{}", e);
                    prop_assert!(region > capacity && cell > capacity, "{} refused: {}", capacity, e);
                }
            }
        }
    }

    #[test]
    fn several_colours_at_once_equal_each_alone(
        s in setup_strategy(),
        trees in prop::collection::vec(tree_strategy(), 2..=4),
    ) {
        let row = s.width * s.format.bytes_per_pixel();
        let data = pixels(row * s.height, row, s.seed, true);
        let frame = Frame::new(&data, s.width, s.height, s.format).unwrap();
        let cfg = config(&s);
        let mut all: Box<Preprocessor<160, 4>> = Box::default();
        let mut one: Box<Preprocessor<160, 1>> = Box::default();
        let together: Vec<_> = {
            let out = all.process(&frame, &trees, &cfg).unwrap();
            (0..trees.len()).map(|i| (*out.grid(i).unwrap(), out.line_pixels(i))).collect()
        };
        for (i, t) in trees.iter().enumerate() {
            let out = one.process(&frame, std::slice::from_ref(t), &cfg).unwrap();
            prop_assert_eq!(together[i], (*out.grid(0).unwrap(), out.line_pixels(0)));
        }
    }

    #[test]
    fn padded_rows_give_the_same_grid(s in setup_strategy(), tree in tree_strategy(), pad in 1usize..16) {
        let row = s.width * s.format.bytes_per_pixel();
        let data = pixels(row * s.height, row, s.seed, s.coarse);
        let stride = row + pad;
        let mut padded = vec![0xA5u8; stride * s.height];
        for y in 0..s.height {
            padded[y * stride..y * stride + row].copy_from_slice(&data[y * row..(y + 1) * row]);
        }
        let cfg = config(&s);
        let mut pre: Box<Preprocessor<160, 1>> = Box::default();
        let tight = *pre
            .process(&Frame::new(&data, s.width, s.height, s.format).unwrap(), std::slice::from_ref(&tree), &cfg)
            .unwrap()
            .grid(0)
            .unwrap();
        let f = Frame::with_stride(&padded, s.width, s.height, stride, s.format).unwrap();
        let out = pre.process(&f, std::slice::from_ref(&tree), &cfg).unwrap();
        prop_assert_eq!(out.grid(0).unwrap(), &tight);
    }

    /// Any geometry and settings: an error or a grid, never a panic.
    #[test]
    fn any_settings_give_an_error_or_a_grid(
        w in 1usize..80, h in 1usize..80, k in prop_oneof![Just(1usize), Just(3), Just(5), Just(7)],
        gw in 0usize..70, gh in 0usize..70,
        roi in prop::option::of((0usize..100, 0usize..100, 0usize..100, 0usize..100)),
    ) {
        let data = vec![200u8; w * h * 3];
        let frame = Frame::new(&data, w, h, PixelFormat::Rgb888).unwrap();
        let cfg = Config::new()
            .with_blur(Blur::from_size(k).unwrap())
            .with_grid(gw, gh)
            .with_roi(roi.map(|(x, y, width, height)| Roi { x, y, width, height }));
        let tree = Tree::new("all", &[Node::Leaf(true)]).unwrap();
        let mut pre: Box<Preprocessor<64, 1>> = Box::default();
        match pre.process(&frame, std::slice::from_ref(&tree), &cfg) {
            Ok(out) => prop_assert_eq!(out.grid(0).unwrap().count_ones() as usize, gw * gh),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}

#[test]
fn errors_name_the_problem() {
    let data = vec![0u8; 100 * 50 * 3];
    let frame = Frame::new(&data, 100, 50, PixelFormat::Rgb888).unwrap();
    let tree = Tree::new("t", &[Node::Leaf(true)]).unwrap();
    let trees = std::slice::from_ref(&tree);
    let mut pre: Box<Preprocessor<64, 1>> = Box::default();
    // 100 pixels in 2 cells: a cell of 50 and the 5x5 blur's border of 2 on each side fit in
    // 64; in one cell they do not.
    assert!(
        pre.process(&frame, trees, &Config::new().with_grid(2, 2))
            .is_ok()
    );
    assert_eq!(
        pre.process(&frame, trees, &Config::new().with_grid(1, 1))
            .err(),
        Some(PreprocessError::TooWide {
            width: 104,
            max: 64
        })
    );
    let roi = |x, y, width, height| {
        Some(Roi {
            x,
            y,
            width,
            height,
        })
    };
    assert_eq!(
        pre.process(&frame, trees, &Config::new().with_roi(roi(0, 0, 64, 20)))
            .err(),
        Some(PreprocessError::SmallerThanGrid {
            width: 64,
            height: 20
        })
    );
    assert!(matches!(
        pre.process(&frame, trees, &Config::new().with_roi(roi(90, 0, 20, 20)))
            .err(),
        Some(PreprocessError::RoiOutsideFrame { .. })
    ));
    assert_eq!(
        pre.process(
            &frame,
            trees,
            &Config::new()
                .with_grid(1, 1)
                .with_blur(Blur::K7)
                .with_roi(roi(0, 0, 3, 3))
        )
        .err(),
        Some(PreprocessError::TooSmallForBlur {
            width: 3,
            height: 3,
            kernel: 7
        })
    );
    assert_eq!(
        pre.process(&frame, &[], &Config::new().with_roi(roi(0, 0, 64, 40)))
            .err(),
        Some(PreprocessError::NoTrees)
    );
    assert_eq!(
        pre.process(
            &frame,
            &[tree.clone(), tree.clone()],
            &Config::new().with_roi(roi(0, 0, 64, 40))
        )
        .err(),
        Some(PreprocessError::TooManyTrees { given: 2, max: 1 })
    );
    assert_eq!(
        pre.process(
            &frame,
            trees,
            &Config::new().with_grid(65, 2).with_roi(roi(0, 0, 64, 40))
        )
        .err(),
        Some(PreprocessError::BadGrid {
            width: 65,
            height: 2
        })
    );
}

/// Bands taller than 255 rows take the per-row counting path; both paths must agree with the
/// reference.
#[test]
fn tall_bands_equal_reference() {
    let (w, h) = (16, 600);
    let data: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
    let frame = Frame::new(&data, w, h, PixelFormat::Rgb888).unwrap();
    let tree = Tree::new(
        "v",
        &[
            Node::Split {
                channel: Channel::V,
                le: 200,
                left: 1,
                right: 2,
            },
            Node::Leaf(false),
            Node::Leaf(true),
        ],
    )
    .unwrap();
    let mut pre: Box<Preprocessor<16, 1>> = Box::default();
    for grid in [(2, 2), (4, 3), (16, 60), (2, 1), (1, 64)] {
        let cfg = Config::new()
            .with_blur(Blur::K3)
            .with_threshold(100)
            .with_grid(grid.0, grid.1);
        let out = pre
            .process(&frame, std::slice::from_ref(&tree), &cfg)
            .unwrap();
        let want = stages::run(&frame, &tree, &cfg);
        assert_eq!(out.grid(0).unwrap(), &want.grid, "{grid:?}");
        let line = want.mask.data.iter().filter(|&&m| m == 255).count() as u32;
        assert_eq!(out.line_pixels(0), line, "{grid:?}");
    }
}
