//! The simulated worlds every simulating command shares (`sim`, `suite`, `transfer`, `dataset
//! synth`, `dataset dagger`): the tracks by name, the named test conditions, the speeds and
//! frame rates driven, and the world options (damaged tape, lens vignetting, the camera's mount
//! and the delay of its frames). Each run's report records them.

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Value, json};
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{ConfigError, MAX_EXPOSURE_S, MAX_LATENCY_S, SimConfig};

/// A tape colour of the simulator.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Tape {
    /// The shipped models' tape.
    #[default]
    Yellow,
    /// Blue.
    Blue,
    /// Red.
    Red,
    /// Green.
    Green,
    /// Black.
    Black,
}

impl Tape {
    /// Every colour, in the order of the help text.
    pub const ALL: [Tape; 5] = [
        Tape::Yellow,
        Tape::Blue,
        Tape::Red,
        Tape::Green,
        Tape::Black,
    ];

    /// The colour's name, as the command line and the tree files spell it.
    pub fn name(self) -> &'static str {
        match self {
            Tape::Yellow => "yellow",
            Tape::Blue => "blue",
            Tape::Red => "red",
            Tape::Green => "green",
            Tape::Black => "black",
        }
    }

    /// The tape's RGB colour in the simulator.
    pub fn rgb(self) -> [u8; 3] {
        trajguide_hal_mock::sim::tape_colour(self.name()).unwrap_or([215, 225, 45])
    }
}

impl std::fmt::Display for Tape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.name())
    }
}

/// The light of a simulated run.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Light {
    /// Gain 1.
    #[default]
    Full,
    /// Gain 0.45.
    Low,
}

impl Light {
    /// The light gain.
    pub fn gain(self) -> f32 {
        match self {
            Light::Full => 1.0,
            Light::Low => 0.45,
        }
    }

    /// The name, as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            Light::Full => "full",
            Light::Low => "low",
        }
    }
}

/// The light of generated data: one of [`Light`], or drawn per track or image.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Lighting {
    /// A gain drawn from 0.45 to 1.
    #[default]
    Mixed,
    /// Gain 1.
    Full,
    /// Gain 0.45.
    Low,
}

impl Lighting {
    /// The light gain: fixed, or drawn from `uniform` (0..1) when mixed.
    pub fn gain(self, uniform: impl FnOnce() -> f32) -> f32 {
        match self {
            Lighting::Full => Light::Full.gain(),
            Lighting::Low => Light::Low.gain(),
            Lighting::Mixed => 0.45 + 0.55 * uniform(),
        }
    }
}

/// Parses a track name: `oval`, `figure8`, `s-curve`, `random:SEED` (gentle) or `hard:SEED`
/// (turns down to 0.3 m, a hairpin, chicanes; [`Track::hard`]).
pub fn track(name: &str) -> Result<Track> {
    let seed = |s: &str| -> Result<u64> {
        s.parse()
            .with_context(|| format!("track seed `{s}` is not a number"))
    };
    Ok(match name {
        "oval" => Track::oval(2.0, 1.3),
        "figure8" => Track::figure8(2.0),
        "s-curve" => Track::s_curve(2.0),
        other => match (other.strip_prefix("random:"), other.strip_prefix("hard:")) {
            (Some(s), _) => Track::random(seed(s)?, 2.0),
            (_, Some(s)) => Track::hard(seed(s)?),
            _ => bail!(
                "track `{other}` is not one of oval, figure8, s-curve, random:SEED, hard:SEED"
            ),
        },
    })
}

/// What a report says about its track: name, length and how hard it is.
pub fn track_json(name: &str, t: &Track) -> serde_json::Value {
    let round = |x: f32| (x * 1000.0).round() / 1000.0;
    serde_json::json!({
        "name": name,
        "length_m": round(t.length()),
        "min_radius_m": round(t.min_radius()),
        "sharpest_turn_deg_in_1m": round(t.sharpest_turn(1.0)),
        "longest_straight_m": round(t.longest_straight()),
    })
}

/// A named test condition.
#[derive(Clone, Copy, Debug)]
pub struct Condition {
    /// Name.
    pub name: &'static str,
    /// Light gain.
    pub light: f32,
    /// Clutter objects.
    pub clutter: usize,
    /// Occluders across the tape.
    pub occlusion: usize,
    /// Fraction of the tape removed in gaps.
    pub gaps: f32,
    /// Lens vignetting strength.
    pub vignette: f32,
    /// Camera height and tilt, as factors of the default mount (0.5 m, 40°).
    pub mount: (f32, f32),
    /// Frame delay (s).
    pub latency_s: f32,
    /// Exposure time (s): motion blur.
    pub exposure_s: f32,
    /// Exposure drift (± fraction of the light gain).
    pub exposure_drift: f32,
}

impl Condition {
    const FULL: Condition = Condition {
        name: "full",
        light: 1.0,
        clutter: 0,
        occlusion: 0,
        gaps: 0.0,
        vignette: 0.0,
        mount: (1.0, 1.0),
        latency_s: 0.0,
        exposure_s: 0.0,
        exposure_drift: 0.0,
    };
}

/// The conditions of the acceptance tables, and the demo's.
pub const CONDITIONS: &[Condition] = &[
    Condition::FULL,
    Condition {
        name: "low",
        light: 0.45,
        ..Condition::FULL
    },
    Condition {
        name: "clutter",
        clutter: 30,
        ..Condition::FULL
    },
    Condition {
        name: "occlusion",
        occlusion: 6,
        ..Condition::FULL
    },
    Condition {
        name: "low+occlusion",
        light: 0.45,
        occlusion: 6,
        ..Condition::FULL
    },
    Condition {
        name: "gaps",
        gaps: 0.2,
        ..Condition::FULL
    },
    Condition {
        name: "vignette",
        vignette: 0.6,
        ..Condition::FULL
    },
    Condition {
        name: "camera-high",
        mount: (1.2, 1.0),
        ..Condition::FULL
    },
    Condition {
        name: "camera-low",
        mount: (0.8, 1.0),
        ..Condition::FULL
    },
    Condition {
        name: "tilt-up",
        mount: (1.0, 0.8),
        ..Condition::FULL
    },
    Condition {
        name: "tilt-down",
        mount: (1.0, 1.2),
        ..Condition::FULL
    },
    Condition {
        name: "latency",
        latency_s: 0.1,
        ..Condition::FULL
    },
    Condition {
        name: "motion-blur",
        exposure_s: 0.03,
        ..Condition::FULL
    },
    Condition {
        name: "exposure-drift",
        exposure_drift: 0.4,
        ..Condition::FULL
    },
];

/// A condition by name.
pub fn condition(name: &str) -> Result<Condition> {
    match CONDITIONS.iter().find(|c| c.name == name) {
        Some(c) => Ok(*c),
        None => bail!(
            "condition `{name}` is not one of {}",
            CONDITIONS
                .iter()
                .map(|c| c.name)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The simulator settings of a condition.
pub fn sim_config(c: &Condition, seed: u64) -> SimConfig {
    let d = SimConfig::default();
    SimConfig {
        light: c.light,
        clutter: c.clutter,
        occlusion: c.occlusion,
        gaps: c.gaps,
        vignette: c.vignette,
        mount: (d.mount.0 * c.mount.0, d.mount.1 * c.mount.1),
        latency_s: c.latency_s,
        exposure_s: c.exposure_s,
        exposure_drift: c.exposure_drift,
        seed,
        ..d
    }
}

/// The kinds of track a suite drives.
pub const KINDS: &[&str] = &["random", "hard", "figure8", "s-curve"];

/// The track of `kind` for one seed: `random:SEED` and `hard:SEED` are new tracks per seed;
/// `figure8` and `s-curve` are one track each, and the seed changes their noise and objects.
pub fn kind_track(kind: &str, seed: u64) -> Result<String> {
    Ok(match kind {
        "random" | "hard" => format!("{kind}:{seed}"),
        "figure8" | "s-curve" => kind.to_owned(),
        k => bail!("track kind `{k}` is not one of {}", KINDS.join(", ")),
    })
}

/// A speed and frame rate to drive at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Speed {
    /// `v_max` (m/s).
    pub v_max: f32,
    /// Frames per second.
    pub fps: f32,
}

impl std::fmt::Display for Speed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.v_max, self.fps)
    }
}

/// Parses `V@FPS`, e.g. `1.0@15`.
pub fn parse_speed(s: &str) -> Result<Speed> {
    let parsed = s
        .split_once('@')
        .and_then(|(v, f)| Some((v.trim().parse::<f32>().ok()?, f.trim().parse::<f32>().ok()?)));
    match parsed {
        Some((v_max, fps)) if v_max > 0.0 && v_max <= 3.0 && fps > 0.0 && fps <= 60.0 => {
            Ok(Speed { v_max, fps })
        }
        _ => bail!("speed `{s}` is not V@FPS with V in (0, 3] m/s and FPS in (0, 60]"),
    }
}

/// A run's conditions as its report records them, read from the world it ran in.
pub fn conditions_json(sim: &SimConfig, v_max: f32) -> Value {
    json!({
        "light": sim.light,
        "clutter": sim.clutter,
        "occlusion": sim.occlusion,
        "vignette": sim.vignette,
        "gaps": sim.gaps,
        "camera_height_m": sim.mount.0,
        "camera_tilt_deg": sim.mount.1,
        "latency_ms": 1000.0 * sim.latency_s,
        "exposure_ms": 1000.0 * sim.exposure_s,
        "exposure_drift": sim.exposure_drift,
        "fps": sim.fps,
        "speed_mps": v_max,
    })
}

/// Draws a randomised world's camera exposure into `sim` from `r` (uniform in 0..1): an
/// exposure time of 0–30 ms, and in 30 % of worlds a drift of up to ±40 %. One draw for
/// `dataset synth --vary` and `dataset dagger`, whose worlds randomise the same way.
pub fn draw_exposure(sim: &mut SimConfig, r: &mut impl FnMut() -> f32) {
    sim.exposure_s = 0.03 * r();
    sim.exposure_drift = if r() < 0.3 { 0.4 * r() } else { 0.0 };
}

/// `--vignette`, `--gaps`, `--camera-height`, `--camera-tilt`, `--latency`, `--motion-blur`
/// and `--exposure-drift`.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct WorldArgs {
    /// Lens vignetting strength, 0 (none) to 1 (black corners).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::bounds::real(0.0, 1.0))]
    pub vignette: f32,
    /// Fraction of the tape removed, 0 to 0.9, in gaps 5-20 cm long.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::bounds::real(0.0, 0.9))]
    pub gaps: f32,
    /// Camera height above the floor, metres (default 0.5, the D415 mount).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::real(0.1, 2.0))]
    pub camera_height: Option<f32>,
    /// Camera tilt below the horizon, degrees (default 40).
    #[arg(long, allow_hyphen_values = true, value_parser = crate::bounds::real(5.0, 85.0))]
    pub camera_tilt: Option<f32>,
    /// Delay from capture until the frame reaches the guide, milliseconds.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::bounds::real(0.0, 1000.0))]
    pub latency: f32,
    /// Exposure time, milliseconds (0 to 100): frames blur with the robot's motion.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::bounds::real(0.0, 100.0))]
    pub motion_blur: f32,
    /// Light gain swinging by ± this fraction (0 to 0.6) over 6 s, as a hunting
    /// auto-exposure does.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::bounds::real(0.0, 0.6))]
    pub exposure_drift: f32,
}

impl WorldArgs {
    /// `sim` with the options that were given (not at their defaults) applied, checked: a
    /// condition or a drawn world keeps what an option leaves alone.
    pub fn apply(&self, sim: SimConfig) -> Result<SimConfig> {
        let given = |v: f32| (v != 0.0).then_some(v);
        let out = SimConfig {
            vignette: given(self.vignette).unwrap_or(sim.vignette),
            gaps: given(self.gaps).unwrap_or(sim.gaps),
            mount: (
                self.camera_height.unwrap_or(sim.mount.0),
                self.camera_tilt.unwrap_or(sim.mount.1),
            ),
            latency_s: given(self.latency).map_or(sim.latency_s, |ms| ms / 1000.0),
            exposure_s: given(self.motion_blur).map_or(sim.exposure_s, |ms| ms / 1000.0),
            exposure_drift: given(self.exposure_drift).unwrap_or(sim.exposure_drift),
            ..sim
        };
        // The two options given in ms are named in ms, when they are what is out of range.
        let in_ms = |name: &str, v: f32, max_s: f32| {
            anyhow!("{name} {v} ms is not in 0..={}", 1000.0 * max_s)
        };
        out.check().map_err(|e| match e {
            ConfigError::Latency(_) if self.latency != 0.0 => {
                in_ms("--latency", self.latency, MAX_LATENCY_S)
            }
            ConfigError::Exposure(_) if self.motion_blur != 0.0 => {
                in_ms("--motion-blur", self.motion_blur, MAX_EXPOSURE_S)
            }
            e => anyhow!("{e}"),
        })?;
        Ok(out)
    }

    /// The options that differ from the defaults, for a summary line ("" when none does).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.vignette > 0.0 {
            parts.push(format!("vignette {}", self.vignette));
        }
        if self.gaps > 0.0 {
            parts.push(format!("tape gaps {}", self.gaps));
        }
        if let Some(h) = self.camera_height {
            parts.push(format!("camera height {h} m"));
        }
        if let Some(t) = self.camera_tilt {
            parts.push(format!("camera tilt {t} deg"));
        }
        if self.latency > 0.0 {
            parts.push(format!("latency {} ms", self.latency));
        }
        if self.motion_blur > 0.0 {
            parts.push(format!("exposure {} ms", self.motion_blur));
        }
        if self.exposure_drift > 0.0 {
            parts.push(format!("exposure drift {}", self.exposure_drift));
        }
        parts.join(", ")
    }
}
