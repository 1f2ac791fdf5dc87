//! The simulator's expert labels what the robot should do on the branch it is on, also where
//! a figure eight crosses itself.

use std::cell::Cell;
use std::rc::Rc;

use trajguide_core::control::RobotConfig;
use trajguide_hal_mock::sim::Expert;
use trajguide_hal_mock::sim::track::Track;

fn heading(t: &Track, i: usize) -> f32 {
    let p = t.points();
    let (a, b) = (p[i % p.len()], p[(i + 1) % p.len()]);
    (b.1 - a.1).atan2(b.0 - a.0)
}

#[test]
fn the_expert_keeps_its_branch_through_the_figure_eight_crossing() {
    let track = Rc::new(Track::figure8(1.2));
    let n = track.points().len();
    let pose = Rc::new(Cell::new((0.0, 0.0, 0.0)));
    let expert = Expert::new(track.clone(), pose.clone(), RobotConfig::default());
    // Point 0 is the crossing, where the two branches meet at a right angle. Drive along the
    // branch through it, 3 cm to its left: that offset lies on the other branch.
    let mut worst: f32 = 0.0;
    for k in (0..200).rev() {
        let i = n - k;
        let (x, y) = track.points()[i % n];
        let th = heading(&track, i);
        let (px, py) = (x - 0.03 * th.sin(), y + 0.03 * th.cos());
        pose.set((px, py, th));
        let (_, a) = expert.direction();
        if k < 10 {
            worst = worst.max(a.abs());
        }
    }
    // On the branch, 3 cm left of a near-straight line, the pursuit turns gently right.
    assert!(worst < 0.3, "angular label {worst} at the crossing");
}
