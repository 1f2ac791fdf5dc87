//! Ctrl-C (`SIGINT`), `SIGTERM` and `SIGHUP` (the terminal or the ssh session went away) as a
//! flag the robot loops check once per cycle, so they stop the motors before the process ends.
//! A second signal while the first is being handled ends the process at once (exit status 128
//! + the signal); the controller's serial watchdog then stops the motors.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

/// Why a run that saw [`Interrupt::raised`] ended, as printed.
pub const INTERRUPTED: &str = "interrupted (Ctrl-C, SIGTERM or SIGHUP)";

/// Whether Ctrl-C, `SIGTERM` or `SIGHUP` arrived.
#[derive(Clone, Debug)]
pub struct Interrupt(Arc<AtomicBool>);

impl Interrupt {
    /// Installs the handlers for this process.
    pub fn install() -> Result<Interrupt> {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [SIGINT, SIGTERM, SIGHUP] {
            // Registered first, so it sees the flag as it was before this signal set it.
            signal_hook::flag::register_conditional_shutdown(
                signal,
                128 + signal,
                Arc::clone(&flag),
            )
            .context("installing the Ctrl-C handler")?;
            signal_hook::flag::register(signal, Arc::clone(&flag))
                .context("installing the Ctrl-C handler")?;
        }
        Ok(Interrupt(flag))
    }

    /// Sets the flag by hand (a `q` key in raw mode, where Ctrl-C is a key, not a signal).
    pub fn raise(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    /// Whether a signal arrived (or [`Interrupt::raise`] was called).
    pub fn raised(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}
