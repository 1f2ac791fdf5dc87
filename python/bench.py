"""One `Preprocessor.grid` + `Model.infer` call from Python on the 640x480 benchmark frame,
and `trajguide stream` over 1,000 of them, against the in-process criterion benches of the
same work (BENCHMARKS.md, "Python and stream").

    python python/bench.py [--cli target/release/trajguide] [--repeats 7] [--calls 300]
"""

import argparse
import pathlib
import statistics
import subprocess
import tempfile
import time

import numpy as np

import trajguide

REPO = pathlib.Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "firmware" / "fixtures"


def per_call(f, calls, repeats):
    """The median over `repeats` of the mean time of `calls` calls of `f`, in µs."""
    f()
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        runs.append((time.perf_counter() - t) / calls * 1e6)
    return statistics.median(runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cli", default=REPO / "target" / "release" / "trajguide", type=pathlib.Path)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--frames", type=int, default=1000)
    a = ap.parse_args()

    yuyv, _ = trajguide.read_frame(FIXTURE / "frame_640x480.yuyv", 640, 480)
    pre = trajguide.Preprocessor(tree=FIXTURE / "tree.json")
    model = trajguide.Model("mlp")
    grid = pre.grid(yuyv, "yuyv")
    assert grid.sum() > 0
    for name, frame, fmt in [("yuyv", yuyv, "yuyv")]:
        g = per_call(lambda: pre.grid(frame, fmt), a.calls, a.repeats)
        gi = per_call(lambda: model.infer(pre.grid(frame, fmt)), a.calls, a.repeats)
        i = per_call(lambda: model.infer(grid), a.calls * 10, a.repeats)
        print(f"python {name}: grid {g:.1f} µs, infer {i:.1f} µs, grid + infer {gi:.1f} µs")

    guide = trajguide.Guide("mlp", tree=FIXTURE / "tree.json")
    clock = iter(range(10**9))
    s = per_call(lambda: guide.step(yuyv, next(clock) / 30, "yuyv"), a.calls, a.repeats)
    print(f"python yuyv: Guide.step {s:.1f} µs")

    # stream: 1,000 raw frames on stdin (from a file: no producer process competes for the two
    # cores), the shipped int8 MLP, one JSON line each.
    with tempfile.TemporaryFile() as f:
        frame = b"yuyv 640 480\n" + yuyv.tobytes()
        for _ in range(a.frames):
            f.write(frame)
        runs = []
        for _ in range(3):
            f.seek(0)
            t = time.perf_counter()
            out = subprocess.run(
                [str(a.cli), "stream", "--model", "mlp", "--tree", str(FIXTURE / "tree.json")],
                stdin=f,
                capture_output=True,
                check=True,
            )
            runs.append((time.perf_counter() - t) / a.frames * 1e6)
            assert out.stdout.count(b"\n") == a.frames
    print(f"stream yuyv: {statistics.median(runs):.1f} µs per frame over {a.frames} frames (process start included)")


if __name__ == "__main__":
    main()
