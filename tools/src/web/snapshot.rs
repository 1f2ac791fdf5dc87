//! What the loop shows the page, and the slot it leaves it in.
//!
//! The loop [`Slot::publish`]es a [`Snapshot`] once per camera frame: a swap of an `Arc` under a
//! lock that no one holds for longer than a clone, so it never waits on the web threads. The
//! encoder thread takes the newest one when it is free; older ones are dropped unseen.

use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use trajguide_core::PixelFormat;

/// A camera frame as the loop had it (the encoder converts, masks and compresses it).
#[derive(Clone, Debug)]
pub struct Picture {
    /// The pixel bytes, rows packed.
    pub data: Vec<u8>,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB, BGR or YUYV.
    pub format: PixelFormat,
}

/// The loop's numbers at one frame; sent to the page as JSON.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Status {
    /// `sim`, `drive`, `record` or `capture`.
    pub mode: &'static str,
    /// Seconds since the run started (simulated time in `sim`).
    pub t_s: f32,
    /// When the loop made the snapshot: milliseconds since the Unix epoch (the page shows
    /// how old its view is; tests time the loop's reactions without the trip to the page).
    pub wall_ms: u64,
    /// When the loop last changed the commanded direction (teleop runs: `record`, `sim
    /// --controller teleop`), on the same clock as `wall_ms`; 0 when it never did. Tests time
    /// the deadman by it, without the view's delay.
    pub command_ms: u64,
    /// The guide's safety state (or the recorder's).
    pub state: String,
    /// The latest stops, oldest first, each with its time and reason.
    pub stops: Vec<String>,
    /// Commanded linear speed (m/s).
    pub v: f32,
    /// Commanded angular speed (rad/s, positive to the left).
    pub w: f32,
    /// Commanded wheel speeds, left and right (RPM).
    pub rpm: [f32; 2],
    /// Measured wheel speeds, when known (RPM).
    pub measured_rpm: Option<[f32; 2]>,
    /// Frames per second, over the last second or so.
    pub fps: f32,
    /// Loop latency: capture to command (ms); in `sim`, the wall time of the frame's step.
    pub latency_ms: f32,
    /// The steering direction of the newest frame (`linear, angular`, fractions of `v_max` and
    /// `w_max`; in `sim --controller teleop` the page's command), when the line was seen.
    pub direction: Option<[f32; 2]>,
    /// The controller's battery voltage, when one is attached.
    pub battery_v: Option<f32>,
    /// The controller's fault flags, when one is attached and reports any.
    pub faults: Option<String>,
    /// The cross-track error (m), in `sim`.
    pub cte_m: Option<f32>,
    /// Whether rows are being recorded, in `record`.
    pub recording: Option<bool>,
    /// Whether this run takes teleop commands from the page.
    pub teleop: bool,
}

/// Milliseconds since the Unix epoch, now.
pub fn wall_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// One frame's worth of what the page shows.
#[derive(Clone, Debug, Default)]
pub struct Snapshot {
    /// The camera frame, if there was one.
    pub picture: Option<Picture>,
    /// The numbers.
    pub status: Status,
}

/// The newest value of something, numbered, with a wait for a newer one.
#[derive(Debug)]
pub struct Slot<T> {
    cell: Mutex<(u64, Option<Arc<T>>)>,
    changed: Condvar,
}

impl<T> Default for Slot<T> {
    fn default() -> Self {
        Slot {
            cell: Mutex::new((0, None)),
            changed: Condvar::new(),
        }
    }
}

impl<T> Slot<T> {
    /// Replaces the value (the previous one is dropped once its readers are done with it).
    pub fn publish(&self, value: T) {
        let value = Arc::new(value);
        let old = {
            let mut cell = self.cell.lock().unwrap_or_else(|e| e.into_inner());
            cell.0 += 1;
            cell.1.replace(value)
        };
        self.changed.notify_all();
        // Dropped outside the lock: freeing a frame is not the readers' business.
        drop(old);
    }

    /// The number of the newest value (0 before the first).
    pub fn number(&self) -> u64 {
        self.cell.lock().unwrap_or_else(|e| e.into_inner()).0
    }

    /// The value if it is newer than number `seen`, with its number.
    pub fn newer(&self, seen: u64) -> Option<(u64, Arc<T>)> {
        let cell = self.cell.lock().unwrap_or_else(|e| e.into_inner());
        (cell.0 > seen).then(|| cell.1.clone().map(|v| (cell.0, v)))?
    }

    /// Waits up to `timeout` for a value newer than `seen`.
    pub fn wait_newer(&self, seen: u64, timeout: Duration) -> Option<(u64, Arc<T>)> {
        let cell = self.cell.lock().unwrap_or_else(|e| e.into_inner());
        let (cell, _) = self
            .changed
            .wait_timeout_while(cell, timeout, |c| c.0 <= seen)
            .unwrap_or_else(|e| e.into_inner());
        (cell.0 > seen).then(|| cell.1.clone().map(|v| (cell.0, v)))?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reader_sees_only_the_newest_value_once() {
        let slot = Slot::default();
        assert!(slot.newer(0).is_none());
        slot.publish(1);
        slot.publish(2);
        let (n, v) = slot.newer(0).unwrap();
        assert_eq!((n, *v), (2, 2));
        assert!(slot.newer(n).is_none());
        assert!(slot.wait_newer(n, Duration::from_millis(10)).is_none());
    }

    #[test]
    fn a_waiting_reader_wakes_on_publish() {
        let slot = Arc::new(Slot::default());
        let s = slot.clone();
        let t = std::thread::spawn(move || s.wait_newer(0, Duration::from_secs(10)));
        std::thread::sleep(Duration::from_millis(20));
        slot.publish("frame");
        let (n, v) = t.join().unwrap().unwrap();
        assert_eq!((n, *v), (1, "frame"));
    }
}
