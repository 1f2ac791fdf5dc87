#!/usr/bin/env python3
"""Time OpenCV (single-threaded) doing trajguide's preprocessing on a 640x480 frame.

The peer for the Rust implementation: the same stages as tools/scripts/golden.py, on the
firmware frame tests/firmware/fixtures/frame_640x480.yuyv with its tree (tree.json):

  (a) YUYV input: YUYV->RGB, GaussianBlur 5x5, RGB2HSV, tree mask, resize INTER_AREA 32x32,
      threshold (small > 127)
  (b) RGB input (the same frame after conversion): the same without the first stage.

Every stage writes into preallocated output arrays (dst=...), cv2.setNumThreads(1).  The
tree stage is evaluated as efficiently as OpenCV/numpy allow: the tree is turned into the
union of the axis-aligned HSV boxes that lead to "line" leaves (one box for rr_line, i.e.
one cv2.inRange call); a few alternatives (split + threshold + bitwise_and, numpy) are timed
too and the fastest correct one is used for the headline numbers (likewise for the final
threshold).  The resulting bits are checked against expected_grid.txt (the OpenCV golden).

Per-stage times come from a loop that times each call with perf_counter_ns; "total" comes
from a separate loop that runs the whole pipeline without the per-stage timers.  All times
include the Python -> C++ call overhead (a trivial cv2 call is timed and reported as
"call_overhead_us" for reference).

Run from the repository root:
    python3 tools/scripts/bench_opencv.py [--iters 3000] [--warmup 200] [--json]
Requires: pip install opencv-python-headless==5.1.0.95 numpy
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
from golden import eval_tree  # noqa: E402  (reference tree evaluation)

FW = ROOT / "tests" / "firmware" / "fixtures"
W, H, GW, GH, BLUR, T = 640, 480, 32, 32, 5, 127
CH = {"h": 0, "s": 1, "v": 2}


def tree_boxes(tree):
    """Union of HSV boxes [lo, hi] (inclusive) that reach a 'line' leaf."""
    out = []

    def walk(n, lo, hi):
        nd = tree["nodes"][n]
        if "line" in nd:
            if nd["line"] and all(l <= h for l, h in zip(lo, hi)):
                out.append((tuple(lo), tuple(hi)))
            return
        c, le = CH[nd["channel"]], nd["le"]
        l2, h2 = list(lo), list(hi)
        h2[c] = min(h2[c], le)
        walk(nd["left"], lo, h2)
        l2[c] = max(l2[c], le + 1)
        walk(nd["right"], l2, hi)

    walk(0, [0, 0, 0], [255, 255, 255])
    return out


def make_tree_impls(tree, hsv_shape):
    hh, ww = hsv_shape[:2]
    boxes = tree_boxes(tree)
    impls = {}
    tmp = np.empty((hh, ww), np.uint8)
    lo_s = [tuple(float(x) for x in lo) for lo, _ in boxes]
    hi_s = [tuple(float(x) for x in hi) for _, hi in boxes]

    if len(boxes) == 0:
        impls["zeros"] = lambda hsv, mask: mask.fill(0)
    elif len(boxes) == 1:
        lo, hi = lo_s[0], hi_s[0]
        impls["cv2.inRange(1 box)"] = lambda hsv, mask: cv2.inRange(hsv, lo, hi, dst=mask)
    else:
        def inrange_union(hsv, mask):
            cv2.inRange(hsv, lo_s[0], hi_s[0], dst=mask)
            for lo, hi in zip(lo_s[1:], hi_s[1:]):
                cv2.inRange(hsv, lo, hi, dst=tmp)
                cv2.bitwise_or(mask, tmp, dst=mask)
        impls[f"cv2.inRange x{len(boxes)} + bitwise_or"] = inrange_union

    # per-channel thresholds on the planes of the single box (only if it is one box whose
    # constraints are one-sided, as for rr_line: S > 90 and V > 85)
    if len(boxes) == 1:
        lo, hi = boxes[0]
        cons = []
        for c in range(3):
            if lo[c] > 0:
                cons.append((c, cv2.THRESH_BINARY, lo[c] - 1))      # v > lo-1
            if hi[c] < 255:
                cons.append((c, cv2.THRESH_BINARY_INV, hi[c]))      # v <= hi
        planes = [np.empty((hh, ww), np.uint8) for _ in range(3)]
        tmps = [np.empty((hh, ww), np.uint8) for _ in cons]

        def split_thr(hsv, mask):
            pl = cv2.split(hsv, planes)  # writes into the preallocated planes
            for (c, typ, thr), tt in zip(cons, tmps):
                cv2.threshold(pl[c], thr, 255, typ, dst=tt)
            if len(tmps) == 1:
                np.copyto(mask, tmps[0])
            else:
                cv2.bitwise_and(tmps[0], tmps[1], dst=mask)
                for tt in tmps[2:]:
                    cv2.bitwise_and(mask, tt, dst=mask)
        if cons:
            impls["cv2.split + threshold + bitwise_and"] = split_thr

        def extract_cmp(hsv, mask):
            for (c, typ, thr), tt in zip(cons, tmps):
                cv2.extractChannel(hsv, c, dst=planes[c])
                cv2.compare(planes[c], thr, cv2.CMP_GT if typ == cv2.THRESH_BINARY else cv2.CMP_LE, dst=tt)
            if len(tmps) == 1:
                np.copyto(mask, tmps[0])
            else:
                cv2.bitwise_and(tmps[0], tmps[1], dst=mask)
                for tt in tmps[2:]:
                    cv2.bitwise_and(mask, tt, dst=mask)
        if cons:
            impls["cv2.extractChannel + compare + bitwise_and"] = extract_cmp

        def numpy_box(hsv, mask):
            m = np.ones((hh, ww), bool)
            for c in range(3):
                if lo[c] > 0:
                    m &= hsv[..., c] >= lo[c]
                if hi[c] < 255:
                    m &= hsv[..., c] <= hi[c]
            np.multiply(m, 255, out=mask, casting="unsafe")
        impls["numpy compare + and"] = numpy_box
    return impls


def thr_impls():
    return {
        "cv2.compare(CMP_GT)": lambda small, out: cv2.compare(small, T, cv2.CMP_GT, dst=out),
        "cv2.threshold(BINARY)": lambda small, out: cv2.threshold(small, T, 1, cv2.THRESH_BINARY, dst=out),
        "numpy greater": lambda small, out: np.greater(small, T, out=out.view(bool)),
    }


def cpu_jiffies():
    """Non-idle jiffies of all CPUs (from /proc/stat), or None."""
    try:
        f = [int(x) for x in open("/proc/stat").readline().split()[1:]]
        return sum(f[:8]) - f[3] - f[4]  # minus idle and iowait
    except (OSError, ValueError, IndexError):
        return None


def timeit(fn, iters, warmup):
    for _ in range(warmup):
        fn()
    ts = []
    pc = time.perf_counter_ns
    for _ in range(iters):
        t0 = pc()
        fn()
        ts.append(pc() - t0)
    return ts


def timeit_interleaved(fns, iters, warmup):
    """Time several callables round-robin (one call each per round), so that slow drift of
    the machine (VM steal, frequency) affects all of them alike."""
    ts = {n: [] for n in fns}
    pc = time.perf_counter_ns
    for it in range(warmup + iters):
        for n, fn in fns.items():
            t0 = pc()
            fn()
            dt = pc() - t0
            if it >= warmup:
                ts[n].append(dt)
    return ts


def summarize(ts):
    return {"median_us": statistics.median(ts) / 1e3, "mean_us": statistics.fmean(ts) / 1e3,
            "min_us": min(ts) / 1e3}


def main():
    ap = argparse.ArgumentParser(description="OpenCV single-thread timing of the trajguide stages")
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)

    yuyv = np.fromfile(FW / "frame_640x480.yuyv", np.uint8).reshape(H, W, 2)
    tree = json.loads((FW / "tree.json").read_text())
    expected = (FW / "expected_grid.txt").read_text().strip()
    assert len(expected) == GW * GH

    rgb = np.empty((H, W, 3), np.uint8)
    blur = np.empty_like(rgb)
    hsv = np.empty_like(rgb)
    mask = np.empty((H, W), np.uint8)
    small = np.empty((GH, GW), np.uint8)
    bits = np.empty((GH, GW), np.uint8)

    # reference (golden) pipeline for correctness of every candidate
    ref_rgb = cv2.cvtColor(yuyv, cv2.COLOR_YUV2RGB_YUYV)
    ref_hsv = cv2.cvtColor(cv2.GaussianBlur(ref_rgb, (BLUR, BLUR), 0), cv2.COLOR_RGB2HSV)
    ref_mask = eval_tree(tree, ref_hsv)
    ref_small = cv2.resize(ref_mask, (GW, GH), interpolation=cv2.INTER_AREA)
    assert "".join("1" if v > T else "0" for v in ref_small.reshape(-1)) == expected, "golden mismatch"

    # --- choose the fastest correct tree implementation and final threshold
    def pick(impls, arg, ref, same, shape):
        cands, ok = {}, {}
        for name, fn in impls.items():
            out = np.empty(shape, np.uint8)
            fn(arg, out)
            ok[name] = bool(same(out, ref))
            if ok[name]:
                cands[name] = (lambda fn=fn, out=out: fn(arg, out))
        ts = timeit_interleaved(cands, max(300, args.iters // 2), args.warmup // 2)
        res = {n: ({"correct": True, **summarize(ts[n])} if ok[n] else {"correct": False}) for n in impls}
        best = min(cands, key=lambda n: res[n]["median_us"])
        return best, res

    tree_impls = make_tree_impls(tree, ref_hsv.shape)
    tree_name, tree_c = pick(tree_impls, ref_hsv, ref_mask, np.array_equal, (H, W))
    tree_fn = tree_impls[tree_name]
    thr_name, thr_c = pick(thr_impls(), ref_small, ref_small > T, lambda o, r: np.array_equal(o != 0, r), (GH, GW))
    thr_fn = thr_impls()[thr_name]

    stages = [
        ("yuyv_to_rgb", lambda: cv2.cvtColor(yuyv, cv2.COLOR_YUV2RGB_YUYV, dst=rgb)),
        ("gaussian_blur_5", lambda: cv2.GaussianBlur(rgb, (BLUR, BLUR), 0, dst=blur)),
        ("rgb_to_hsv", lambda: cv2.cvtColor(blur, cv2.COLOR_RGB2HSV, dst=hsv)),
        ("tree", lambda: tree_fn(hsv, mask)),
        ("resize_area_32x32", lambda: cv2.resize(mask, (GW, GH), dst=small, interpolation=cv2.INTER_AREA)),
        ("threshold", lambda: thr_fn(small, bits)),
    ]

    def check():
        got = "".join("1" if v else "0" for v in bits.reshape(-1))
        assert got == expected, "bits differ from the golden"

    # Each round runs, in turn: the YUYV pipeline with per-stage timers, the YUYV pipeline
    # untimed inside (total), the RGB pipeline with per-stage timers, the RGB pipeline total.
    # The RGB pipeline starts from its own copy of the converted frame (rgb_in).
    cpu0, wall0, own0 = cpu_jiffies(), time.monotonic(), time.process_time()
    rgb_in = ref_rgb.copy()
    rgb_stages = [("gaussian_blur_5", lambda: cv2.GaussianBlur(rgb_in, (BLUR, BLUR), 0, dst=blur))] + stages[2:]
    pipes = {"yuyv_input": stages, "rgb_input": rgb_stages}
    per = {lab: {n: [] for n, _ in st} for lab, st in pipes.items()}
    tot = {lab: [] for lab in pipes}
    pc = time.perf_counter_ns
    for it in range(args.warmup + args.iters):
        keep = it >= args.warmup
        for lab, st in pipes.items():
            for n, fn in st:
                t0 = pc()
                fn()
                dt = pc() - t0
                if keep:
                    per[lab][n].append(dt)
            check()
            bits.fill(0)
            t0 = pc()
            for _, fn in st:
                fn()
            dt = pc() - t0
            if keep:
                tot[lab].append(dt)
            check()
            bits.fill(0)
    busy = None
    cpu1 = cpu_jiffies()
    if cpu0 is not None and cpu1 is not None:
        ncpu = os.cpu_count() or 1
        hz = os.sysconf("SC_CLK_TCK")
        wall = time.monotonic() - wall0
        other = (cpu1 - cpu0) / hz - (time.process_time() - own0)
        busy = max(0.0, other / wall)  # CPUs' worth of work done by other processes
        busy = {"other_processes_cpus": round(busy, 2), "ncpu": ncpu}
    results = {lab: {"stages": {n: summarize(v) for n, v in per[lab].items()}, "total": summarize(tot[lab]),
                     "sum_of_stage_medians_us": sum(statistics.median(v) for v in per[lab].values()) / 1e3}
               for lab in pipes}

    dummy = np.zeros((1, 1), np.uint8)
    dout = np.zeros((1, 1), np.uint8)
    overhead = summarize(timeit(lambda: cv2.compare(dummy, 0, cv2.CMP_GT, dst=dout), args.iters, args.warmup))

    cpu = "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    report = {
        "opencv": cv2.__version__, "numpy": np.__version__, "python": platform.python_version(),
        "cpu": cpu, "threads": cv2.getNumThreads(), "use_optimized": cv2.useOptimized(),
        "ipp": cv2.ipp.useIPP() if hasattr(cv2, "ipp") else None,
        "frame": "tests/firmware/fixtures/frame_640x480.yuyv", "size": [W, H], "grid": [GW, GH],
        "blur": BLUR, "threshold": T, "iters": args.iters, "warmup": args.warmup,
        "tree_impl": tree_name, "tree_candidates": tree_c,
        "threshold_impl": thr_name, "threshold_candidates": thr_c,
        "call_overhead_us": overhead, "machine_load_during_run": busy, "bits_match_golden": True,
        "results": results,
    }
    if args.json:
        print(json.dumps(report, indent=1))
        return
    print(f"OpenCV {cv2.__version__}, {cpu}, threads={cv2.getNumThreads()}, 640x480 -> 32x32, "
          f"{args.iters} iters (+{args.warmup} warmup); bits == golden: yes")
    print(f"tree stage: {tree_name}; threshold stage: {thr_name}; "
          f"python->cv2 call overhead ~{overhead['median_us']:.2f} us/call")
    if busy:
        print(f"other processes used ~{busy['other_processes_cpus']} of {busy['ncpu']} CPUs during the run"
              + (" -- timings are noisy, trust min more than mean" if busy["other_processes_cpus"] > 0.2 else ""))
    print()
    print(f"{'stage':<22}{'YUYV median':>12}{'mean':>8}{'min':>8}{'RGB median':>12}{'mean':>8}{'min':>8}   (us/frame)")
    a, b = results["yuyv_input"], results["rgb_input"]
    fmt = lambda x: f"{x['median_us']:>12.1f}{x['mean_us']:>8.1f}{x['min_us']:>8.1f}"
    for n, _ in stages:
        sb = b["stages"].get(n)
        print(f"{n:<22}{fmt(a['stages'][n])}{fmt(sb) if sb else f'{chr(45):>12}{chr(45):>8}{chr(45):>8}'}")
    print(f"{'sum of stage medians':<22}{a['sum_of_stage_medians_us']:>12.1f}{'':>16}{b['sum_of_stage_medians_us']:>12.1f}")
    print(f"{'total (untimed stages)':<22}{fmt(a['total'])}{fmt(b['total'])}")
    print()
    print("tree candidates (median us):", ", ".join(
        f"{n}: {c['median_us']:.1f}" if c["correct"] else f"{n}: WRONG" for n, c in tree_c.items()))
    print("threshold candidates (median us):", ", ".join(
        f"{n}: {c['median_us']:.2f}" if c["correct"] else f"{n}: WRONG" for n, c in thr_c.items()))


if __name__ == "__main__":
    main()
