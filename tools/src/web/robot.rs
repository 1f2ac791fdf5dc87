//! The live view on the robot (`drive`, `record`, `capture --web`): starting it, copying a
//! frame for it only while a page is open, the controller's telemetry, and a frame rate.

use anyhow::Result;
use trajguide_core::hal::{Camera, Captured, Instant};
use trajguide_core::roboteq::Telemetry;
use trajguide_core::{Config, Frame, Tree};

use super::{Picture, Status, View, Viewer, WebArgs};

/// Starts the live view when `--web` was given and prints its address (stderr).
pub fn start(web: &WebArgs, config: Config, tree: &Tree, teleop: bool) -> Result<Option<Viewer>> {
    let Some(addr) = web.web else {
        return Ok(None);
    };
    let v = Viewer::start(
        addr,
        View {
            config,
            tree: tree.clone(),
            teleop,
        },
    )?;
    crate::output::stderr(&format!("{}\n", v.banner()));
    Ok(Some(v))
}

/// `frame` with its rows packed.
pub fn picture(frame: &Frame<'_>) -> Picture {
    let mut data =
        Vec::with_capacity(frame.width() * frame.height() * frame.format().bytes_per_pixel());
    for y in 0..frame.height() {
        data.extend_from_slice(frame.row(y).unwrap_or_default());
    }
    Picture {
        data,
        width: frame.width(),
        height: frame.height(),
        format: frame.format(),
    }
}

/// Whether to copy a frame for the page and publish it ([`Viewer::wants_frame`]): otherwise
/// the live view costs the loop nothing.
pub fn watched(viewer: Option<&Viewer>) -> bool {
    viewer.is_some_and(|v| v.wants_frame())
}

/// The controller's measured speeds, battery voltage and fault flags into `status`.
pub fn telemetry(status: &mut Status, t: &Telemetry) {
    status.measured_rpm = t.speeds.map(|s| [s.left_rpm, s.right_rpm]);
    status.battery_v = t.volts.map(|v| v.battery);
    status.faults = t.faults.filter(|f| !f.is_empty()).map(|f| f.to_string());
}

/// A camera that keeps a copy of the frame it hands out, when asked to: how `drive` shows
/// the frame the guide consumed.
pub struct Tap<'c, C> {
    /// The camera.
    pub inner: &'c mut C,
    /// Copy the next frames.
    pub copy: bool,
    /// The last frame copied.
    pub taken: Option<Picture>,
}

impl<C: Camera> Camera for Tap<'_, C> {
    type Error = C::Error;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, C::Error> {
        let r = self.inner.poll_frame(now);
        if self.copy
            && let Ok(c) = &r
        {
            self.taken = Some(picture(&c.frame));
        }
        r
    }
}

/// Frames per second from capture times, smoothed.
#[derive(Clone, Copy, Debug, Default)]
pub struct Rate {
    last: Option<Instant>,
    interval_s: Option<f32>,
}

impl Rate {
    /// A frame captured at `t`.
    pub fn frame(&mut self, t: Instant) {
        if let Some(prev) = self.last.replace(t) {
            let dt = t.seconds_since(prev);
            self.interval_s = Some(self.interval_s.map_or(dt, |a| 0.8 * a + 0.2 * dt));
        }
    }

    /// The rate (0 before two frames).
    pub fn fps(&self) -> f32 {
        self.interval_s.map_or(0.0, |dt| 1.0 / dt.max(1e-6))
    }
}
