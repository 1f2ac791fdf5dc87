//! The RealSense D415's colour camera over V4L2, in pure Rust (ioctls through `rustix`; no
//! libv4l, no bindgen).
//!
//! - **Finding it** ([`find_d415`]): sysfs, not udev ([`sysfs`]): the nodes on the D415's USB
//!   interface 3 (vendor `8086`, product `0ad3`), then, on the device itself ([`probe`]), the
//!   lowest-numbered one that is a streaming video-capture node offering YUYV at 640x480 (the
//!   metadata node the kernel adds on the same interface is not).
//! - **Opening it** ([`V4l2Camera::open`]): checks the capabilities, sets 640x480 YUYV and
//!   `1/fps` seconds per frame (fps 6, 15 or 30; a driver that picks anything else is refused,
//!   naming what it picked), turns `exposure_auto_priority` off so that auto-exposure may not
//!   lower the frame rate in dim light (a device without that control is noted in
//!   [`V4l2Camera::notes`], not refused), maps [`V4l2Config::buffers`] buffers and starts
//!   streaming. Dropping the camera stops streaming and unmaps the buffers.
//! - **Frames** ([`Camera::poll_frame`]): the device is non-blocking, so a poll never waits. It
//!   dequeues every filled buffer, delivers the newest intact one and hands the others straight
//!   back to the driver ([`V4l2Camera::skipped`]); gaps in the driver's frame counter are frames
//!   that never reached us ([`V4l2Camera::lost`]). The frame borrows the mmap'ed buffer itself —
//!   no copy: that buffer stays out of the driver's ring until the next poll, which returns it
//!   first (so with 4 buffers the driver always has 3 to fill).
//! - **Time**: the camera's clock is `CLOCK_MONOTONIC` in microseconds since the camera was
//!   opened ([`V4l2Camera::now`]; std's `Instant` on Linux is the same clock). A frame is stamped
//!   with the driver's capture time (UVC: `CLOCK_MONOTONIC` at the start of the frame) on that
//!   clock, or with the poll's `now` if the driver's timestamps are on another clock. A poll
//!   reads no clock: the caller passes `now` on that clock, and it decides the capture timeout.
//! - **Faults**: no intact frame for [`V4l2Config::timeout`] after streaming started or after the
//!   last frame is [`V4l2Error::Timeout`] (kind
//!   [`ErrorKind::Timeout`](trajguide_core::hal::ErrorKind::Timeout)); a device that went away
//!   (`ENODEV`) is [`V4l2Error::Disconnected`] (kind
//!   [`ErrorKind::Disconnected`](trajguide_core::hal::ErrorKind::Disconnected)).
//!
//! Finding and probing live in `v4l2::find`, the errors in `v4l2::error` (both re-exported
//! here). The struct layouts and the `unsafe` ioctl and mmap calls are confined to one private
//! module (`v4l2::sys`), whose docs give the safety argument.

use std::path::{Path, PathBuf};
use std::time::Duration;

use rustix::io::Errno;
use trajguide_core::hal::{Camera, Captured, Instant};
use trajguide_core::{Frame, PixelFormat};

mod error;
mod find;
#[allow(unsafe_code)]
mod sys;
pub mod sysfs;

pub use error::{V4l2Error, fourcc_text};
pub use find::{find_d415, probe};

use error::ioctl_error;
use find::open_capture;
use sys::{Dequeued, Stream};

/// Frame width the camera is set to.
pub const WIDTH: u32 = 640;
/// Frame height the camera is set to.
pub const HEIGHT: u32 = 480;
/// The frame rates the D415 colour camera offers at 640x480 YUYV.
pub const FRAME_RATES: [u32; 3] = [6, 15, 30];

/// Settings of a [`V4l2Camera`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct V4l2Config {
    /// Frames per second: 6, 15 or 30 ([`FRAME_RATES`]). Default 15.
    pub fps: u32,
    /// How long without a frame is a capture timeout. Default 1 s.
    pub timeout: Duration,
    /// How many mmap buffers to ask the driver for, 2 to 32 (it may grant fewer). Default 4.
    pub buffers: u32,
}

impl Default for V4l2Config {
    fn default() -> V4l2Config {
        V4l2Config {
            fps: 15,
            timeout: Duration::from_secs(1),
            buffers: 4,
        }
    }
}

/// `fps` if it is one of [`FRAME_RATES`], else [`V4l2Error::UnsupportedFps`].
pub fn check_fps(fps: f32) -> Result<u32, V4l2Error> {
    FRAME_RATES
        .into_iter()
        .find(|&r| r as f32 == fps)
        .ok_or(V4l2Error::UnsupportedFps(fps))
}

/// `CLOCK_MONOTONIC` in microseconds.
fn monotonic_us() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    let secs = u64::try_from(t.tv_sec).unwrap_or(0);
    let micros = u64::try_from(t.tv_nsec).unwrap_or(0) / 1000;
    secs.saturating_mul(1_000_000).saturating_add(micros)
}

/// What one poll does with the buffers it dequeued.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Pick {
    /// Position in the batch of the buffer to deliver: the newest intact one.
    deliver: Option<usize>,
    /// Buffers dequeued but not delivered (older than the delivered one, or corrupt).
    skipped: u64,
    /// Frames missing from the driver's sequence numbers, before and within the batch.
    lost: u64,
    /// Sequence number of the newest buffer of the batch.
    last_sequence: Option<u32>,
}

/// Picks from `batch` (buffers in dequeue order): a buffer is intact if the driver did not flag
/// it as corrupt and it holds at least `needed` bytes. `last_sequence` is the sequence number of
/// the last buffer dequeued before.
fn pick(batch: &[Dequeued], needed: usize, mut last_sequence: Option<u32>) -> Pick {
    let intact =
        |d: &Dequeued| d.flags & sys::BUF_FLAG_ERROR == 0 && d.bytesused as usize >= needed;
    let deliver = batch.iter().rposition(intact);
    let mut lost = 0;
    for d in batch {
        if let Some(s) = last_sequence
            && d.sequence > s
        {
            lost += u64::from(d.sequence - s - 1);
        }
        last_sequence = Some(d.sequence);
    }
    Pick {
        deliver,
        skipped: batch.len() as u64 - u64::from(deliver.is_some()),
        lost,
        last_sequence,
    }
}

/// The D415 colour camera (or any V4L2 device offering 640x480 YUYV) as the core [`Camera`]
/// (see the module docs).
#[derive(Debug)]
pub struct V4l2Camera {
    path: PathBuf,
    card: String,
    config: V4l2Config,
    stream: Stream,
    /// Bytes from one row to the next, as the driver set it.
    stride: usize,
    /// `CLOCK_MONOTONIC` (µs) when the camera was opened: zero of its clock.
    origin_us: u64,
    /// The buffer lent out by the last poll, to be requeued by the next.
    held: Option<u32>,
    /// Reused storage for the buffers one poll dequeues.
    batch: Vec<Dequeued>,
    /// When streaming started or the last frame was delivered (camera clock).
    last_frame_at: Instant,
    last_sequence: Option<u32>,
    delivered: u64,
    skipped: u64,
    lost: u64,
    last_timestamp: Option<Instant>,
    last_error: Option<String>,
    notes: Vec<String>,
}

impl V4l2Camera {
    /// Opens the D415's colour node found from `/sys` ([`find_d415`]).
    pub fn open_d415(config: V4l2Config) -> Result<V4l2Camera, V4l2Error> {
        check_fps(config.fps as f32)?;
        let path = find_d415(Path::new("/sys"), Path::new("/dev"))?;
        V4l2Camera::open(&path, config)
    }

    /// Opens the V4L2 device `path` (`/dev/videoN`) for 640x480 YUYV at `config.fps` and starts
    /// streaming (see the module docs for each step and its error).
    pub fn open(path: &Path, config: V4l2Config) -> Result<V4l2Camera, V4l2Error> {
        let fps = check_fps(config.fps as f32)?;
        let origin_us = monotonic_us();
        let (device, caps) = open_capture(path)?;
        let pix = device
            .set_format(WIDTH, HEIGHT, sys::PIX_FMT_YUYV)
            .map_err(|e| ioctl_error(path, "set 640x480 YUYV (VIDIOC_S_FMT)", e))?;
        if (pix.width, pix.height, pix.pixelformat) != (WIDTH, HEIGHT, sys::PIX_FMT_YUYV) {
            return Err(V4l2Error::FormatRefused {
                path: path.to_owned(),
                width: pix.width,
                height: pix.height,
                fourcc: pix.pixelformat,
            });
        }
        let row = WIDTH as usize * PixelFormat::Yuyv422.bytes_per_pixel();
        let stride = (pix.bytesperline as usize).max(row);
        let got = device
            .set_frame_interval(1, fps)
            .map_err(|e| ioctl_error(path, "set the frame rate (VIDIOC_S_PARM)", e))?;
        // Drivers store the interval in their own units (UVC: 100 ns), so 1/fps may come back
        // as a near-equal fraction.
        let honoured = got.is_some_and(|(n, d)| {
            n > 0 && (f64::from(d) / f64::from(n) - f64::from(fps)).abs() < 0.01 * f64::from(fps)
        });
        if !honoured {
            return Err(V4l2Error::FrameRateRefused {
                path: path.to_owned(),
                fps,
                got,
            });
        }
        let mut notes = Vec::new();
        match device.set_control(sys::CID_EXPOSURE_AUTO_PRIORITY, 0) {
            Ok(()) => {}
            Err(Errno::INVAL) => notes.push(format!(
                "{}: no exposure_auto_priority control; in dim light auto-exposure may lower the \
                 frame rate",
                path.display()
            )),
            Err(e) => {
                return Err(ioctl_error(
                    path,
                    "turn off exposure_auto_priority (VIDIOC_S_CTRL)",
                    e,
                ));
            }
        }
        let stream = device
            .into_stream(config.buffers.clamp(2, 32))
            .map_err(|e| ioctl_error(path, "start mmap streaming", e))?;
        let mut camera = V4l2Camera {
            path: path.to_owned(),
            card: caps.card,
            config,
            batch: Vec::with_capacity(stream.buffers()),
            stream,
            stride,
            origin_us,
            held: None,
            last_frame_at: Instant(0),
            last_sequence: None,
            delivered: 0,
            skipped: 0,
            lost: 0,
            last_timestamp: None,
            last_error: None,
            notes,
        };
        camera.last_frame_at = camera.now();
        Ok(camera)
    }

    /// The device file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The device's name, as its driver gives it.
    pub fn card(&self) -> &str {
        &self.card
    }

    /// The settings it was opened with.
    pub fn config(&self) -> V4l2Config {
        self.config
    }

    /// What was noted while opening (a missing `exposure_auto_priority` control), for the log.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The number of mmap buffers the driver granted.
    pub fn buffers(&self) -> usize {
        self.stream.buffers()
    }

    /// Sleeps until a frame is ready or `timeout` has passed, whichever is first. Errors are
    /// left to the next poll, which reports them.
    pub fn wait(&self, timeout: Duration) {
        // An error here is not a busy loop: the next poll fails too and ends the caller's run.
        let _ = self.stream.wait(timeout);
    }

    /// Now on the camera's clock: `CLOCK_MONOTONIC` since the camera was opened.
    pub fn now(&self) -> Instant {
        Instant(monotonic_us().saturating_sub(self.origin_us))
    }

    /// Frames delivered so far.
    pub fn delivered(&self) -> u64 {
        self.delivered
    }

    /// Frames that were captured but not delivered: [`skipped`](V4l2Camera::skipped) plus
    /// [`lost`](V4l2Camera::lost).
    pub fn dropped(&self) -> u64 {
        self.skipped + self.lost
    }

    /// Frames that reached us but were not delivered: older than a newer ready frame (the caller
    /// polled late), or flagged corrupt by the driver.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Frames that never reached us: gaps in the driver's frame counter (all buffers were full,
    /// or the frame was lost on USB).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// The capture time of the last frame delivered.
    pub fn last_timestamp(&self) -> Option<Instant> {
        self.last_timestamp
    }

    /// The text of the last error returned (the guide only keeps its kind).
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn fail(&mut self, e: V4l2Error) -> V4l2Error {
        self.last_error = Some(e.to_string());
        e
    }

    /// Requeues the buffer lent out last time, dequeues every ready buffer and requeues all but
    /// the newest intact one, which it returns (dequeued).
    fn take_newest(&mut self, now: Instant) -> Result<Option<Dequeued>, V4l2Error> {
        let path = &self.path;
        let requeue_op = "requeue a buffer (VIDIOC_QBUF)";
        if let Some(index) = self.held {
            self.stream
                .requeue(index)
                .map_err(|e| ioctl_error(path, requeue_op, e))?;
            self.held = None;
        }
        self.batch.clear();
        let dequeued = loop {
            match self.stream.dequeue() {
                Ok(Some(d)) => self.batch.push(d),
                Ok(None) => break Ok(()),
                Err(e) => break Err(ioctl_error(path, "dequeue a buffer (VIDIOC_DQBUF)", e)),
            }
        };
        let needed = self.stride * HEIGHT as usize;
        let mut p = pick(&self.batch, needed, self.last_sequence);
        if dequeued.is_err() {
            // Nothing is delivered after an error: every buffer taken goes back to the ring.
            p.deliver = None;
        }
        // Every buffer but the one delivered goes back, even when one of them fails.
        let mut requeued = Ok(());
        for (i, d) in self.batch.iter().enumerate() {
            if Some(i) != p.deliver
                && let Err(e) = self.stream.requeue(d.index)
                && requeued.is_ok()
            {
                requeued = Err(ioctl_error(path, requeue_op, e));
            }
        }
        dequeued?;
        requeued?;
        self.skipped += p.skipped;
        self.lost += p.lost;
        self.last_sequence = p.last_sequence;
        let newest = p.deliver.map(|i| self.batch[i]);
        if let Some(d) = newest {
            self.held = Some(d.index);
            self.last_frame_at = now;
        }
        Ok(newest)
    }

    fn deliver(&mut self, d: Dequeued, now: Instant) -> nb::Result<Captured<'_>, V4l2Error> {
        let timestamp =
            if d.flags & sys::BUF_FLAG_TIMESTAMP_MASK == sys::BUF_FLAG_TIMESTAMP_MONOTONIC {
                Instant(d.timestamp_us.saturating_sub(self.origin_us))
            } else {
                now
            };
        let needed = self.stride * HEIGHT as usize;
        let bytes = self.stream.bytes(d.index, needed).unwrap_or(&[]);
        match Frame::with_stride(
            bytes,
            WIDTH as usize,
            HEIGHT as usize,
            self.stride,
            PixelFormat::Yuyv422,
        ) {
            Ok(frame) => {
                self.delivered += 1;
                self.last_timestamp = Some(timestamp);
                Ok(Captured { frame, timestamp })
            }
            Err(error) => {
                let e = V4l2Error::Frame {
                    path: self.path.clone(),
                    error,
                };
                self.last_error = Some(e.to_string());
                Err(nb::Error::Other(e))
            }
        }
    }
}

/// Polls at `now`, on [`V4l2Camera::now`]'s clock: the time only decides the capture timeout
/// (frames carry the driver's capture time).
impl Camera for V4l2Camera {
    type Error = V4l2Error;

    fn poll_frame(&mut self, now: Instant) -> nb::Result<Captured<'_>, V4l2Error> {
        match self.take_newest(now) {
            Ok(Some(d)) => self.deliver(d, now),
            Ok(None) => {
                let waited = Duration::from_micros(now.0.saturating_sub(self.last_frame_at.0));
                if waited > self.config.timeout {
                    Err(nb::Error::Other(self.fail(V4l2Error::Timeout {
                        path: self.path.clone(),
                        waited,
                    })))
                } else {
                    Err(nb::Error::WouldBlock)
                }
            }
            Err(e) => Err(nb::Error::Other(self.fail(e))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn buf(index: u32, sequence: u32, bytesused: u32, flags: u32) -> Dequeued {
        Dequeued {
            index,
            bytesused,
            flags,
            sequence,
            timestamp_us: 0,
        }
    }

    #[test]
    fn a_poll_delivers_the_newest_intact_buffer_and_counts_the_rest() {
        // Nothing ready.
        let p = pick(&[], 100, Some(7));
        assert_eq!(
            (p.deliver, p.skipped, p.lost, p.last_sequence),
            (None, 0, 0, Some(7))
        );
        // Three ready in a row after frame 7: the newest goes out, two are skipped.
        let batch = [buf(0, 8, 100, 0), buf(1, 9, 100, 0), buf(2, 10, 100, 0)];
        let p = pick(&batch, 100, Some(7));
        assert_eq!(
            (p.deliver, p.skipped, p.lost, p.last_sequence),
            (Some(2), 2, 0, Some(10))
        );
        // The driver lost 8 and 9 (no free buffer); the newest is corrupt, so 11 goes out.
        let batch = [
            buf(3, 10, 100, 0),
            buf(0, 11, 100, 0),
            buf(1, 12, 100, sys::BUF_FLAG_ERROR),
        ];
        let p = pick(&batch, 100, Some(7));
        assert_eq!((p.deliver, p.skipped, p.lost), (Some(1), 2, 2));
        // A short buffer is not intact either; nothing to deliver, both count as skipped.
        let batch = [buf(0, 1, 99, 0), buf(1, 2, 0, sys::BUF_FLAG_ERROR)];
        let p = pick(&batch, 100, None);
        assert_eq!(
            (p.deliver, p.skipped, p.lost, p.last_sequence),
            (None, 2, 0, Some(2))
        );
        // A counter that restarts is not counted as a loss.
        let p = pick(&[buf(0, 0, 100, 0)], 100, Some(500));
        assert_eq!((p.deliver, p.lost), (Some(0), 0));
    }

    #[test]
    fn only_6_15_and_30_fps_are_accepted() {
        for fps in FRAME_RATES {
            assert_eq!(check_fps(fps as f32).unwrap(), fps);
        }
        for fps in [7.0, 0.0, 15.5, -15.0, f32::NAN, 60.0] {
            assert!(matches!(check_fps(fps), Err(V4l2Error::UnsupportedFps(_))));
        }
    }
}
