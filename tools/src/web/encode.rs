//! The encoder thread: the newest snapshot, when a page is open, to the JSON and JPEG the
//! pages are sent. It runs at most once per snapshot (no faster than the camera) and at most
//! [`MAX_VIEW_FPS`] times a second: on a 2-core robot at 30 fps, encoding every frame took
//! CPU time the loop needed.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use image::codecs::jpeg::JpegEncoder;
use trajguide_core::{Frame, Preprocessor};
use tungstenite::{Bytes, Utf8Bytes};

use super::View;
use super::server::Shared;
use super::snapshot::{Picture, Snapshot};
use crate::stages;

/// One snapshot as the pages get it.
#[derive(Clone, Debug)]
pub struct Encoded {
    /// The status, the grid (`"grid"`: `grid_h` rows of `grid_w` `0`/`1`, top row first) and
    /// the sequence number.
    pub json: Utf8Bytes,
    /// The camera frame at half size with the line mask tinted in, when there was one.
    pub jpeg: Option<Bytes>,
}

/// The most snapshots encoded per second.
pub const MAX_VIEW_FPS: f32 = 10.0;

pub(super) fn run(shared: &Shared) {
    let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
    let mut seen = 0;
    while !shared.stop.load(Ordering::Relaxed) {
        let Some((n, snap)) = shared
            .snapshots
            .wait_newer(seen, Duration::from_millis(100))
        else {
            continue;
        };
        seen = n;
        if shared.viewers.load(Ordering::Relaxed) == 0 {
            continue;
        }
        shared.ready.store(false, Ordering::Relaxed);
        let started = Instant::now();
        let viewers = shared.viewers.load(Ordering::Relaxed);
        shared
            .encoded
            .publish(encode(&snap, &shared.view, &mut pre, n, viewers));
        // The snapshots that come meanwhile are skipped, and so is the newest of them: it was
        // made while `ready` was false, so it has no picture unless it came with the one just
        // encoded. The next one encoded is the first made after `ready`, which the loop gave a
        // frame. (Taking the newest here left the loops that publish a status every frame,
        // `record` and `capture`, showing almost no pictures: the encoder took a status-only
        // snapshot as soon as it woke and went back to its pause.)
        let next = Duration::from_secs_f32(1.0 / MAX_VIEW_FPS);
        std::thread::sleep(next.saturating_sub(started.elapsed()));
        shared.ready.store(true, Ordering::SeqCst);
        seen = seen.max(shared.snapshots.number());
    }
}

/// The page's message for `snap` (number `seq`, `viewers` pages open).
pub fn encode(
    snap: &Snapshot,
    view: &View,
    pre: &mut Preprocessor<640, 1, 5>,
    seq: u64,
    viewers: usize,
) -> Encoded {
    let mut json = serde_json::to_value(&snap.status).unwrap_or_default();
    json["seq"] = seq.into();
    json["viewers"] = viewers.into();
    let mut jpeg = None;
    if let Some(p) = &snap.picture
        && let Ok(frame) = Frame::new(&p.data, p.width, p.height, p.format)
    {
        if let Ok(out) = pre.process(&frame, std::slice::from_ref(&view.tree), &view.config)
            && let Some(g) = out.grid(0)
        {
            let rows: Vec<String> = (0..g.height())
                .map(|y| {
                    (0..g.width())
                        .map(|x| if g.get(x, y) { '1' } else { '0' })
                        .collect()
                })
                .collect();
            json["grid"] = rows.into();
        }
        jpeg = overlay_jpeg(&frame, p, view).map(Bytes::from);
    }
    Encoded {
        json: json.to_string().into(),
        jpeg,
    }
}

/// The frame at half size, the colour tree's mask tinted magenta and the region of interest
/// outlined, as JPEG.
fn overlay_jpeg(frame: &Frame<'_>, p: &Picture, view: &View) -> Option<Vec<u8>> {
    let mut whole = view.config;
    whole.roi = None;
    let rgb = stages::to_rgb(frame, &whole);
    let (w, h) = ((p.width / 2).max(1), (p.height / 2).max(1));
    let mut half = stages::Image {
        width: w,
        height: h,
        channels: 3,
        data: Vec::with_capacity(w * h * 3),
    };
    for y in 0..h {
        for x in 0..w {
            let i = ((2 * y).min(p.height - 1) * p.width + (2 * x).min(p.width - 1)) * 3;
            half.data.extend_from_slice(rgb.data.get(i..i + 3)?);
        }
    }
    let mask = stages::tree_mask(&stages::to_hsv(&half), &view.tree);
    for (px, &m) in half.data.chunks_exact_mut(3).zip(&mask.data) {
        if m > 0 {
            let tint = [255u16, 0, 255];
            for (c, t) in px.iter_mut().zip(tint) {
                *c = ((*c as u16 * 2 + t * 3) / 5) as u8;
            }
        }
    }
    if let Some(r) = view.config.roi {
        let (x0, y0) = (r.x / 2, r.y / 2);
        let (x1, y1) = (
            ((r.x + r.width) / 2).min(w).saturating_sub(1).max(x0),
            ((r.y + r.height) / 2).min(h).saturating_sub(1).max(y0),
        );
        let mut put = |x: usize, y: usize| {
            let i = (y * w + x) * 3;
            half.data[i..i + 3].copy_from_slice(&[0, 255, 255]);
        };
        for x in x0..=x1 {
            put(x, y0);
            put(x, y1);
        }
        for y in y0..=y1 {
            put(x0, y);
            put(x1, y);
        }
    }
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, 80)
        .encode(
            &half.data,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        )
        .ok()?;
    Some(out)
}
