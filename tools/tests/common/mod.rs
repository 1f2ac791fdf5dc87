//! What the CLI test crates share: running the binary, scratch directories, the shipped
//! tree, rendered curve frames, and the "one error line" check.
// Each test crate uses a different subset.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use trajguide_core::control::RobotConfig;
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{Expert, SimConfig, World};

/// Runs `trajguide args` in `dir` to the end.
pub fn trajguide(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trajguide"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run trajguide")
}

/// A fresh directory under the system temp dir, unique to this test process.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The project's test fixtures.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

/// The shipped yellow-tape tree.
pub fn tree() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/trees/yellow.json")
        .display()
        .to_string()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Each `(args, needle)` run in `dir` fails with one `error: ...` line containing `needle`.
pub fn assert_one_error_line(cases: &[(&[&str], &str)], dir: &Path) {
    for (args, needle) in cases {
        let o = trajguide(args, dir);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(needle),
            "{args:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// Renders `n` frames of the simulator's oval just before a left-hand curve into `left/`, and
/// the same frames mirrored (a right-hand curve) into `right/`.
pub fn curve_frames(dir: &Path, n: usize) -> (PathBuf, PathBuf) {
    let world = World::new(Track::oval(2.0, 1.3), SimConfig::default());
    let expert = Expert::new(
        world.track.clone(),
        world.pose.clone(),
        RobotConfig::default(),
    );
    let (left, right) = (dir.join("left"), dir.join("right"));
    std::fs::create_dir_all(&left).unwrap();
    std::fs::create_dir_all(&right).unwrap();
    let pts = world.track.points().to_vec();
    let (w, h) = world.config.image;
    let mut rgb = vec![0u8; w * h * 3];
    let mut written = 0;
    let mut best = f32::MIN;
    for k in (0..pts.len()).step_by(4) {
        let (p, q) = (pts[k], pts[(k + 5) % pts.len()]);
        world.pose.set((p.0, p.1, (q.1 - p.1).atan2(q.0 - p.0)));
        // A clear left turn ahead, by the simulator's own expert.
        best = best.max(expert.direction().1);
        if expert.direction().1 < 0.3 {
            continue;
        }
        world.render(&mut rgb, k as u64);
        let img = image::RgbImage::from_raw(w as u32, h as u32, rgb.clone()).unwrap();
        img.save(left.join(format!("f{written:03}.png"))).unwrap();
        image::imageops::flip_horizontal(&img)
            .save(right.join(format!("f{written:03}.png")))
            .unwrap();
        written += 1;
        if written == n {
            break;
        }
    }
    assert_eq!(written, n, "the oval has no left curve? sharpest {best}");
    (left, right)
}
