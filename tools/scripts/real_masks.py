#!/usr/bin/env python3
"""Ground-truth line masks for the real camera frames in tests/fixtures/real_masks/.

The line geometry comes from labels, never from a colour threshold over the whole image:

* racingrobot/: the upstream hand labels (three points on the line, bottom upwards;
  ``labels_racingrobot.json`` is a verbatim copy).  The polyline through them is extended to
  the image bottom along its first segment and half a line width beyond the top point.  Its
  width follows the perspective model ``w(y) = RR_WIDTH_SLOPE * (y - RR_WIDTH_Y0)``, measured
  from the frames (``--measure`` re-derives it).  The line is painted as separate patches, so
  the mask is then refined inside a band of ``RR_BAND_FACTOR * w + RR_BAND_MARGIN`` around the
  polyline: a pixel is line if its Lab b* (yellowness) rises above the row's floor level (median
  b* outside the band) by at least half of the local peak rise (full width at half maximum of
  each blurred patch) and by at least ``RR_MIN_RISE``.  Nothing outside the band is ever line.

* r2d2/: hand labels made for this project (``labels_r2d2.json``): strokes of ``[x, y, width]``
  points along the centre of each straight piece of dark tape, square ends.  Refinement only
  moves the edges: inside ``w/2 - R2_EDGE`` of the centre is always line, beyond
  ``w/2 + R2_EDGE`` never; in between a pixel is line if it is darker than the midpoint of the
  local tape and floor grey levels (measured per 10 px along the stroke).

Usage (from the workspace root):

    python3 tools/scripts/real_masks.py [--copy-from /work/shared/data] [--overlays /tmp/overlays]
    python3 tools/scripts/real_masks.py --measure      # re-measure the racingrobot width model

``--copy-from`` copies the original frames into the fixture directories first; without it the
masks are re-made from the frames already there.  Needs numpy and opencv-python(-headless).
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "real_masks"

# Perspective width model for racingrobot (perpendicular width in pixels at image row y),
# fitted by `--measure` to the half-maximum widths of the patches (see measure_racingrobot).
RR_WIDTH_SLOPE = 0.414
RR_WIDTH_Y0 = 63.2
RR_MIN_WIDTH = 8.0
RR_BAND_FACTOR = 1.5  # band = 1.5 line widths, for the spread of the hand-clicked points
RR_BAND_MARGIN = 6.0
RR_MIN_RISE = 12.0  # b* units above the floor
RR_MIN_PEAK = 20.0  # a patch must rise at least this much to count at all
RR_PEAK_RADIUS = 1.0  # look for the patch maximum within this many line widths
RR_CHROMA_SIGMA = 1.5
R2_EDGE = 3.0  # r2d2: refinement zone, pixels either side of the labelled edge


def rr_width(y):
    return np.maximum(RR_MIN_WIDTH, RR_WIDTH_SLOPE * (np.asarray(y, float) - RR_WIDTH_Y0))


# ---------------------------------------------------------------------------------------------
# Geometry: a polyline of (x, y, width) vertices painted as a strip with square ends and round
# joints.  Returns, per pixel, whether it lies inside the strip grown by `grow` pixels either
# side (and `cap` pixels beyond the ends), plus the position along the polyline.


def strip(shape, pts, scale=1.0, grow=0.0, cap=0.0):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    inside = np.zeros(shape, bool)
    along = np.full(shape, np.nan)
    best = np.full(shape, np.inf)
    pts = np.asarray(pts, float)
    t0 = 0.0
    n = len(pts)
    for i in range(n - 1):
        (x0, y0, w0), (x1, y1, w1) = pts[i], pts[i + 1]
        dx, dy = x1 - x0, y1 - y0
        seg = np.hypot(dx, dy)
        if seg == 0:
            continue
        ux, uy = dx / seg, dy / seg
        u = (xx - x0) * ux + (yy - y0) * uy  # along the segment
        d = np.abs(-(xx - x0) * uy + (yy - y0) * ux)  # across
        lo = -cap if i == 0 else 0.0
        hi = seg + cap if i == n - 2 else seg
        uc = np.clip(u, 0, seg)
        half = 0.5 * scale * (w0 + (w1 - w0) * uc / seg) + grow
        m = (u >= lo) & (u <= hi) & (d <= half)
        inside |= m
        closer = m & (d < best)
        best[closer] = d[closer]
        along[closer] = t0 + u[closer]
        t0 += seg
    for i in range(1, n - 1):  # round joints
        x0, y0, w0 = pts[i]
        d = np.hypot(xx - x0, yy - y0)
        inside |= d <= 0.5 * scale * w0 + grow
    return inside, along


def strip_distance(shape, pts):
    """Signed-free distance to the polyline centre (clamped to the ends) and its half width."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    best = np.full(shape, np.inf)
    half = np.zeros(shape)
    along = np.zeros(shape)
    pts = np.asarray(pts, float)
    t0 = 0.0
    for i in range(len(pts) - 1):
        (x0, y0, w0), (x1, y1, w1) = pts[i], pts[i + 1]
        dx, dy = x1 - x0, y1 - y0
        seg = np.hypot(dx, dy)
        if seg == 0:
            continue
        u = np.clip(((xx - x0) * dx + (yy - y0) * dy) / seg, 0, seg)
        d = np.hypot(xx - (x0 + u * dx / seg), yy - (y0 + u * dy / seg))
        m = d < best
        best[m] = d[m]
        half[m] = 0.5 * (w0 + (w1 - w0) * u[m] / seg)
        along[m] = t0 + u[m]
        t0 += seg
    return best, half, along


# ---------------------------------------------------------------------------------------------
# racingrobot


def rr_polyline(points, height):
    """Label points (bottom upwards) as (x, y, w) vertices, extended to below the image bottom
    along the first segment and half a width beyond the top point along the last segment."""
    p = np.asarray(points, float)
    (xa, ya), (xb, yb) = p[0], p[1]
    ybot = height + 2.0
    xbot = xa + (xb - xa) * (ybot - ya) / (yb - ya)
    (xc, yc), (xd, yd) = p[-2], p[-1]
    seg = np.hypot(xd - xc, yd - yc)
    ext = 0.5 * float(rr_width(yd))
    xtop, ytop = xd + (xd - xc) / seg * ext, yd + (yd - yc) / seg * ext
    verts = [(xbot, ybot)] + [tuple(q) for q in p] + [(xtop, ytop)]
    return [(x, y, float(rr_width(y))) for x, y in verts]


def rr_rise(img_bgr, band):
    """Lab b* above the floor level of each row (median b* of the row outside the band)."""
    b = cv2.cvtColor(img_bgr, cv2.COLOR_BGR2Lab)[:, :, 2].astype(np.float32)
    # JPEG chroma is subsampled and blocky: smooth it a little so that edges are not ragged
    b = cv2.GaussianBlur(b, (0, 0), RR_CHROMA_SIGMA).astype(float)
    rise = np.zeros_like(b)
    for y in range(b.shape[0]):
        if not band[y].any():
            continue
        outside = b[y, ~band[y]]
        floor = np.median(outside) if outside.size >= 20 else np.median(b[y])
        rise[y] = b[y] - floor
    return rise


def rr_mask(img_bgr, points):
    h, w = img_bgr.shape[:2]
    verts = rr_polyline(points, h)
    base, _ = strip((h, w), verts)
    band, _ = strip((h, w), verts, scale=RR_BAND_FACTOR, grow=RR_BAND_MARGIN, cap=RR_BAND_MARGIN)
    # the floor level is taken away from a wider zone so that the patch halo does not raise it
    wide, _ = strip((h, w), verts, scale=RR_BAND_FACTOR, grow=RR_BAND_MARGIN + 12, cap=0)
    rise = rr_rise(img_bgr, wide)
    # local peak: the largest rise within one line width (row-dependent radius), so that the
    # threshold is half the maximum of the patch a pixel belongs to
    peak = np.zeros_like(rise)
    radii = np.clip(np.round(RR_PEAK_RADIUS * rr_width(np.arange(h))), 3, None).astype(int)
    r_in_band = rise * band
    for r in np.unique(radii):
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        dil = cv2.dilate(r_in_band.astype(np.float32), k)
        rows = radii == r
        peak[rows] = dil[rows]
    line = band & (peak >= RR_MIN_PEAK) & (rise >= np.maximum(RR_MIN_RISE, 0.5 * peak))
    line = clean(line, min_area=12) & band
    return line, base, band


def clean(mask, min_area, close=True):
    """Drops specks, fills holes and (if `close`) smooths away 1 px notches."""
    m = mask.astype(np.uint8)
    if close:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    n, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    out = np.zeros(mask.shape, bool)
    for i in range(1, n):
        if st[i, cv2.CC_STAT_AREA] >= min_area:
            out |= lab == i
    # fill holes
    inv = (~out).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    for i in range(1, n):
        x, y, bw, bh, _ = st[i]
        touches = x == 0 or y == 0 or x + bw == mask.shape[1] or y + bh == mask.shape[0]
        if not touches:
            out |= lab == i
    return out  # callers AND this with their band again


def measure_racingrobot(images, labels):
    """Half-maximum width of every patch at its strongest row, perpendicular to the labelled
    polyline, then a least-squares line w = a * (y - y0) through the untruncated ones."""
    rows = []
    for name, pts in sorted(labels.items()):
        img = cv2.imread(str(images / name))
        h, w = img.shape[:2]
        verts = rr_polyline(pts, h)
        near, _ = strip((h, w), [(x, y, 90.0) for x, y, _ in verts])
        far, _ = strip((h, w), [(x, y, 160.0) for x, y, _ in verts])
        rise = rr_rise(img, far)
        n, lab, _, _ = cv2.connectedComponentsWithStats(((rise > 12) & near).astype(np.uint8))
        for i in range(1, n):
            m = lab == i
            if m.sum() < 20:
                continue
            y, x = np.unravel_index(np.argmax(np.where(m, rise, -1e9)), m.shape)
            pk = rise[y, x]
            if pk < 20:
                continue
            l = r = x
            while l > 0 and rise[y, l - 1] >= pk / 2:
                l -= 1
            while r < w - 1 and rise[y, r + 1] >= pk / 2:
                r += 1
            if l == 0 or r == w - 1:
                continue  # cut by the image edge
            # slope of the polyline at row y
            k = max(i for i in range(len(verts) - 1) if verts[i][1] >= y or i == 0)
            (x0, y0, _), (x1, y1, _) = verts[k], verts[k + 1]
            s = (x1 - x0) / (y1 - y0)
            rows.append((name, y, (r - l + 1) / np.hypot(1, s), pk))
    y = np.array([r[1] for r in rows], float)
    wd = np.array([r[2] for r in rows], float)
    a, b = np.polyfit(y, wd, 1)
    for r in sorted(rows, key=lambda r: r[1]):
        print("%s row %3d width %5.1f (peak rise %3.0f)" % r)
    print("fit: w(y) = %.3f * (y - %.1f), rms residual %.1f px, %d patches"
          % (a, -b / a, np.sqrt(np.mean((a * y + b - wd) ** 2)), len(rows)))


# ---------------------------------------------------------------------------------------------
# r2d2


def r2_mask(img_bgr, strokes):
    h, w = img_bgr.shape[:2]
    grey = cv2.cvtColor(img_bgr, cv2.COLOR_BGR2GRAY).astype(float)
    line = np.zeros((h, w), bool)
    if not strokes:
        return line, line.copy(), line.copy()
    bands = [strip((h, w), s["points"], grow=R2_EDGE, cap=R2_EDGE)[0] for s in strokes]
    anyband = np.any(bands, axis=0)
    base = np.zeros((h, w), bool)
    for s, band in zip(strokes, bands):
        pts = s["points"]
        inner, _ = strip((h, w), pts, grow=-R2_EDGE, cap=-R2_EDGE)
        core, _ = strip((h, w), pts, grow=-6, cap=-6)
        full, _ = strip((h, w), pts)
        base |= full
        dist, half, along = strip_distance((h, w), pts)
        ring = (dist > half + 4) & (dist < half + 12) & ~anyband
        # position along the stroke in 10 px bins; tape and floor level per bin
        bins = (along // 10).astype(int)
        thr = np.full((h, w), np.nan)
        dark_all = np.median(grey[core]) if core.any() else np.median(grey[inner | full])
        light_all = np.median(grey[ring]) if ring.any() else np.median(grey[~anyband])
        for bi in np.unique(bins[band]):
            sel = bins == bi
            dk = grey[core & sel]
            lt = grey[ring & (np.abs(bins - bi) <= 1)]
            dark = np.median(dk) if dk.size >= 5 else dark_all
            light = np.median(lt) if lt.size >= 5 else light_all
            thr[sel] = 0.5 * (dark + light)
        edge = band & ~inner
        line |= inner | (edge & (grey < thr))
    line = clean(line, min_area=12, close=False) & anyband
    return line, base, anyband


# ---------------------------------------------------------------------------------------------


def overlay(img_bgr, mask, base, band, zoom):
    o = img_bgr.copy()
    big = cv2.resize(o, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
    for m, colour in ((band, (255, 128, 0)), (base, (0, 200, 255)), (mask, (0, 0, 255))):
        mb = cv2.resize(m.astype(np.uint8) * 255, None, fx=zoom, fy=zoom,
                        interpolation=cv2.INTER_NEAREST)
        cs, _ = cv2.findContours(mb, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(big, cs, -1, colour, 1)
    return big


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--copy-from", type=Path, help="shared data dir with racingrobot/ and r2d2/")
    ap.add_argument("--overlays", type=Path, help="write outline overlays here (not committed)")
    ap.add_argument("--measure", action="store_true", help="re-measure the racingrobot widths")
    a = ap.parse_args()

    rr_labels = json.loads((FIXTURES / "labels_racingrobot.json").read_text())
    r2_labels = {k: v for k, v in json.loads((FIXTURES / "labels_r2d2.json").read_text()).items()
                 if not k.startswith("_")}
    sets = {"racingrobot": rr_labels, "r2d2": r2_labels}
    if a.copy_from:
        for name, labels in sets.items():
            d = FIXTURES / name
            d.mkdir(parents=True, exist_ok=True)
            for f in labels:
                shutil.copyfile(a.copy_from / name / f, d / f)
    if a.measure:
        measure_racingrobot(FIXTURES / "racingrobot", rr_labels)
        return
    if a.overlays:
        a.overlays.mkdir(parents=True, exist_ok=True)
    for name, labels in sets.items():
        d = FIXTURES / name
        line_px = total = 0
        for f in sorted(labels):
            img = cv2.imread(str(d / f), cv2.IMREAD_COLOR)
            if img is None:
                sys.exit(f"{d / f}: missing (run with --copy-from)")
            if name == "racingrobot":
                mask, base, band = rr_mask(img, labels[f])
            else:
                mask, base, band = r2_mask(img, labels[f]["strokes"])
            stem = Path(f).stem
            cv2.imwrite(str(d / f"{stem}_mask.png"), mask.astype(np.uint8) * 255)
            line_px += int(mask.sum())
            total += mask.size
            inter = (mask & base).sum()
            union = (mask | base).sum()
            print("%s/%s: line %.1f %% of pixels, IoU with the unrefined strip %.2f"
                  % (name, f, 100 * mask.mean(), inter / union if union else 1.0))
            if a.overlays:
                zoom = 2 if name == "racingrobot" else 4
                cv2.imwrite(str(a.overlays / f"{name}_{stem}.png"),
                            overlay(img, mask, base, band, zoom))
        print("%s: %d images, line pixels %.1f %%" % (name, len(labels), 100 * line_px / total))


if __name__ == "__main__":
    main()
