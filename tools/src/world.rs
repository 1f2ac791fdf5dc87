//! The simulated world's options every simulating command shares (`sim`, `suite`, `dataset
//! synth`, `dataset dagger`): damaged tape, lens vignetting, the camera's mount and the delay
//! of its frames. Each run's report records them.

use anyhow::{Result, anyhow};
use serde_json::{Value, json};
use trajguide_hal_mock::sim::{ConfigError, MAX_EXPOSURE_S, MAX_LATENCY_S, SimConfig};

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
