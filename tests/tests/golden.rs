//! The fused streaming pass and the stage-by-stage reference, each against OpenCV 5.1's own
//! outputs (`tests/fixtures/golden.json`, made by `tools/scripts/golden.py`): real frames from two
//! public robots and synthetic frames, every blur size, several grids, thresholds and regions.

use trajguide_core::Preprocessor;
use trajguide_tests::{crc32, golden_cases};
use trajguide_tools::stages;

#[test]
fn fused_pass_is_bit_identical_to_opencv() {
    let cases = golden_cases();
    assert!(cases.len() > 100, "only {} golden cases", cases.len());
    let mut failures = Vec::new();
    let mut whole: Box<Preprocessor<1024, 1>> = Box::default();
    assert_eq!(compare(&mut *whole, "whole rows", &cases, &mut failures), 0);
    // Rows of 64 pixels: every frame wider than that is processed in strips of whole cells.
    let mut strips: Box<Preprocessor<64, 1>> = Box::default();
    let refused = compare(&mut *strips, "64-pixel strips", &cases, &mut failures);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(
        refused * 10 < cases.len(),
        "{refused} of {} cases have a cell too wide for 64-pixel rows",
        cases.len()
    );
}

/// Runs every case through `pre`, in each build of the row pass this CPU runs (the baseline one,
/// then AVX2 where it has it), adding mismatches to `failures`; returns the cases refused
/// because a grid cell does not fit the preprocessor's rows.
fn compare<const W: usize>(
    pre: &mut Preprocessor<W, 1>,
    label: &str,
    cases: &[trajguide_tests::Case],
    failures: &mut Vec<String>,
) -> usize {
    let mut refused = 0;
    let builds = [(false, "baseline"), (true, "avx2")];
    for (c, &(avx2, build)) in cases
        .iter()
        .flat_map(|c| builds.iter().map(move |b| (c, b)))
    {
        pre.set_avx2(avx2);
        if avx2 && !pre.runs_avx2() {
            continue;
        }
        let frame = c.frame.frame().unwrap();
        let out = match pre.process(&frame, std::slice::from_ref(&c.tree), &c.config) {
            Ok(out) => out,
            Err(trajguide_core::PreprocessError::TooWide { .. }) if W < frame.width() => {
                refused += !avx2 as usize;
                continue;
            }
            Err(e) => panic!("{} ({label}): {e}", c.name),
        };
        let grid = out.grid(0).unwrap();
        let bits: Vec<bool> = grid.iter().collect();
        if bits != c.grid_bits || out.line_pixels(0) != c.line_pixels {
            failures.push(format!(
                "{} ({label}, {build} build): {} of {} cells differ, line pixels {} vs OpenCV {}",
                c.name,
                bits.iter()
                    .zip(&c.grid_bits)
                    .filter(|(a, b)| a != b)
                    .count(),
                bits.len(),
                out.line_pixels(0),
                c.line_pixels
            ));
        }
    }
    refused
}

#[test]
fn every_reference_stage_matches_opencv() {
    let mut failures = Vec::new();
    for c in golden_cases() {
        let frame = c.frame.frame().unwrap();
        let s = stages::run(&frame, &c.tree, &c.config);
        let got = [&s.rgb, &s.blurred, &s.hsv, &s.mask].map(|i| crc32(&i.data));
        for (stage, (g, want)) in ["rgb", "blur", "hsv", "mask"]
            .iter()
            .zip(got.iter().zip(c.crc))
        {
            if *g != want {
                failures.push(format!("{}: stage {stage} differs", c.name));
            }
        }
        if s.small.data != c.small {
            failures.push(format!("{}: INTER_AREA values differ", c.name));
        }
        if s.grid.iter().collect::<Vec<_>>() != c.grid_bits {
            failures.push(format!("{}: grid differs", c.name));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
