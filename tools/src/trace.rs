//! `sim --trace`: every control step of a simulated run as one CSV row, for finding out why a
//! lap was lost (`docs/hard-worlds.md`, "Why a lap was lost"). A row holds what the guide saw and did
//! and where the robot was: the pose and its distance from the line, the safety state, whether
//! a new frame came in and what the line rule made of it, the steering direction and the
//! wheel commands.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use trajguide_hal_mock::sim::StepView;

/// The CSV's header row.
pub const HEADER: &str = "t_s,x_m,y_m,heading_rad,cte_m,state,new_frame,sight,direction_l,direction_a,command_left_rpm,command_right_rpm,wheel_left_rpm,wheel_right_rpm";

/// The rows of one run, kept in memory (about 100 bytes a step: 600 KB for 120 s at 50 Hz).
pub struct Trace {
    text: String,
}

impl Default for Trace {
    fn default() -> Trace {
        Trace::new()
    }
}

impl Trace {
    /// A trace of no step yet: the header row alone.
    pub fn new() -> Trace {
        Trace {
            text: format!("{HEADER}\n"),
        }
    }

    /// Appends the row of one step.
    pub fn push(&mut self, v: &StepView<'_>) {
        let s = v.step;
        // The state's and the sight's texts can hold commas; they never hold quotes.
        let state = crate::web::sim::state_text(s.state);
        let sight = s.sight.map(|x| format!("\"{x}\"")).unwrap_or_default();
        let (l, a) = match s.direction {
            Some((l, a)) => (format!("{l:.4}"), format!("{a:.4}")),
            None => (String::new(), String::new()),
        };
        let _ = writeln!(
            self.text,
            "{:.3},{:.4},{:.4},{:.4},{:.4},\"{state}\",{},{sight},{l},{a},{:.2},{:.2},{:.2},{:.2}",
            v.now.0 as f64 * 1e-6,
            v.pose.0,
            v.pose.1,
            v.pose.2,
            v.cte_m,
            u8::from(s.new_frame),
            s.command.left_rpm,
            s.command.right_rpm,
            v.wheels.left_rpm,
            v.wheels.right_rpm,
        );
    }

    /// Writes the CSV to `path` (a temporary name, then renamed).
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::atomic::write(path, self.text.as_bytes())
    }
}
