//! Survey scenes: still views of generated tracks with their exact ground-truth tape masks, the
//! input of the colour-tree trainer (`trajguide dataset survey`).
//!
//! Every scene is a random track and a pose near the line, in light gain 0.45–1 (or a fixed
//! gain) with 10–29
//! clutter objects (a third of the tape's hue) and up to 3 occluders. A *varied* scene also
//! draws, from its own stream:
//!
//! - the floor: concrete, wood or tiles, with a light gradient of 0–0.4 and 0–4 shadows;
//! - lens vignetting 0–0.8 and sensor noise 0–12 levels;
//! - the camera mount: height and tilt within ±20 % of the default (0.5 m, 40°);
//! - tape gaps (10–40 % of the length) in a quarter of the scenes;
//! - no tape at all in every tenth scene (numbers 5, 15, 25, ...), so the mask is all black
//!   and only floor, clutter and occluders are in view.
//!
//! A *plain* scene is exactly what the survey rendered before scenes were varied.

use super::render::{Look, Material};
use super::track::Track;
use super::{SimConfig, World, uniform};

/// What a varied scene drew.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Variation {
    /// Floor material.
    pub material: Material,
    /// Light gain.
    pub light: f32,
    /// Light gradient across the floor.
    pub gradient: f32,
    /// Shadows.
    pub shadows: usize,
    /// Vignetting strength.
    pub vignette: f32,
    /// Sensor noise (± levels).
    pub noise: u8,
    /// Camera height (m) and tilt (degrees).
    pub mount: (f32, f32),
    /// Fraction of the tape removed in gaps.
    pub gaps: f32,
    /// Whether tape is laid (false: no tape in view, all-black mask).
    pub tape: bool,
    /// Clutter objects (a third of the tape's hue).
    pub clutter: usize,
}

/// A survey: which scenes to draw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Survey {
    /// Tape colour.
    pub tape: [u8; 3],
    /// Seed of every draw.
    pub seed: u64,
    /// The unvaried scenes of earlier versions.
    pub plain: bool,
    /// A fixed light gain (the simulator's full light is 1, low light 0.45); `None` draws it
    /// from 0.45–1. Fixing it changes nothing else of a scene.
    pub light: Option<f32>,
    /// Whether a third of the clutter takes the tape's hue (decoys, the default); without, the
    /// same objects in the same places have random colours.
    pub decoys: bool,
}

impl Survey {
    /// The default survey: varied, mixed light, with decoys.
    pub fn new(tape: [u8; 3], seed: u64) -> Survey {
        Survey {
            tape,
            seed,
            plain: false,
            light: None,
            decoys: true,
        }
    }

    /// Scene number `i`: the world with its pose set, and what was varied (`None` when
    /// `plain`).
    pub fn scene(&self, i: usize) -> (World, Option<Variation>) {
        scene(self, i)
    }

    /// The noise seed of scene `i`'s frame (what [`World::render`] takes).
    pub fn frame_seed(&self, i: usize) -> u64 {
        self.seed ^ i as u64
    }
}

fn scene(o: &Survey, i: usize) -> (World, Option<Variation>) {
    let (tape, seed, plain) = (o.tape, o.seed, o.plain);
    let mut r = uniform(seed ^ (i as u64 * 104_729));
    let drawn = 0.45 + 0.55 * r();
    let mut sim = SimConfig {
        tape,
        light: o.light.unwrap_or(drawn),
        mount: (0.45 + 0.1 * r(), 35.0 + 10.0 * r()),
        clutter: 10 + (r() * 20.0) as usize,
        occlusion: (r() * 4.0) as usize,
        seed: seed ^ i as u64,
        ..SimConfig::default()
    };
    let variation = (!plain).then(|| {
        // Its own stream, so the plain draws (track, pose) stay as they were.
        let mut v = uniform(seed ^ (i as u64 * 104_729) ^ 0x5EED_F100);
        let default = SimConfig::default().mount;
        let variation = Variation {
            material: [Material::Concrete, Material::Wood, Material::Tiles]
                [(v() * 3.0) as usize % 3],
            light: sim.light,
            gradient: 0.4 * v(),
            shadows: (v() * 5.0) as usize,
            vignette: 0.8 * v(),
            noise: (v() * 13.0) as u8,
            mount: (default.0 * (0.8 + 0.4 * v()), default.1 * (0.8 + 0.4 * v())),
            gaps: if v() < 0.25 { 0.1 + 0.3 * v() } else { 0.0 },
            tape: i % 10 != 5,
            clutter: sim.clutter,
        };
        sim.look = Look {
            material: variation.material,
            gradient: variation.gradient,
            shadows: variation.shadows,
            no_decoys: !o.decoys,
        };
        sim.vignette = variation.vignette;
        sim.noise = variation.noise;
        sim.mount = variation.mount;
        sim.gaps = variation.gaps;
        sim.no_tape = !variation.tape;
        variation
    });
    sim.look.no_decoys = !o.decoys;
    let world = World::new(Track::random(seed.wrapping_add(i as u64), 1.6 + r()), sim);
    let pts = world.track.points();
    let k = (r() * pts.len() as f32) as usize % pts.len();
    let (p, q) = (pts[k], pts[(k + 5) % pts.len()]);
    let heading = (q.1 - p.1).atan2(q.0 - p.0) + (r() - 0.5) * 0.7;
    let side = (r() - 0.5) * 0.3;
    world.pose.set((
        p.0 - side * heading.sin(),
        p.1 + side * heading.cos(),
        heading,
    ));
    (world, variation)
}
