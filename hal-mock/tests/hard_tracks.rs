//! `hard:SEED` tracks keep their promises on seeds of every range: radius never below 0.3 m,
//! a hairpin of at least 150° within 1 m, straights of at most 3 m, closed and smooth, a start
//! on a straight.

use trajguide_hal_mock::sim::track::{HARD_MIN_RADIUS, Track};

#[test]
fn hard_tracks_keep_their_promises() {
    for seed in (0..12).chain([977, 123_456, u64::MAX]) {
        let t = Track::hard(seed);
        let (r, turn, straight) = (t.min_radius(), t.sharpest_turn(1.0), t.longest_straight());
        eprintln!(
            "hard:{seed}: {:.1} m, min radius {r:.3} m, sharpest {turn:.0} deg in 1 m, longest straight {straight:.2} m",
            t.length()
        );
        assert!(r >= HARD_MIN_RADIUS * 0.97, "hard:{seed}: radius {r}");
        assert!(r <= 0.35, "hard:{seed}: no tight turn ({r})");
        assert!(turn >= 150.0, "hard:{seed}: sharpest turn {turn}");
        assert!(straight <= 3.05, "hard:{seed}: straight {straight}");
        // Closed: the last point is a step from the first, and steps are ~1 cm.
        let p = t.points();
        let gap = |a: (f32, f32), b: (f32, f32)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
        assert!(gap(p[p.len() - 1], p[0]) < 0.02, "hard:{seed}: not closed");
        assert!(p.windows(2).all(|w| gap(w[0], w[1]) < 0.02));
        // The start is on a straight: no curvature within 20 cm either side of it.
        let k = t.curvatures();
        let n = k.len();
        assert!(
            (0..20).all(|d| k[d] < 0.05 && k[n - 1 - d] < 0.05),
            "hard:{seed}: starts in a turn"
        );
    }
    // Different seeds, different tracks; the same seed, the same track.
    assert_ne!(Track::hard(1).points()[100], Track::hard(2).points()[100]);
    assert_eq!(Track::hard(5).points(), Track::hard(5).points());
}

#[test]
fn gentle_tracks_measure_as_gentle() {
    let oval = Track::oval(2.0, 1.3);
    assert!(oval.min_radius() > 0.5, "{}", oval.min_radius());
    let circle = Track::random(0, 2.0);
    assert!(circle.sharpest_turn(1.0) < 90.0);
}
