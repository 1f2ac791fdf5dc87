#!/usr/bin/env python3
"""Time onnxruntime on trajguide's two reference networks (the baseline for the Rust engine).

Run from the repository root, after tools/scripts/nn_reference.py has made the fixtures:

    pip install onnxruntime==1.32.0 numpy==2.4.6
    python3 tools/scripts/bench_onnxruntime.py            # table
    python3 tools/scripts/bench_onnxruntime.py --json     # one JSON object on stdout
    python3 tools/scripts/bench_onnxruntime.py --iterations 5000 --max-seconds 10

What it measures: tests/fixtures/nn/mlp.onnx and cnn.onnx (override with --models), one
InferenceSession each on the CPUExecutionProvider with intra_op_num_threads = 1,
inter_op_num_threads = 1, ORT_ENABLE_ALL graph optimisations and sequential execution;
input = one 1024-bit grid (batch 1, float32; by default the 10%-density input that
reference.json dumps per layer, else a seeded random 10% grid). Each model gets --warmup
untimed runs, then up to --iterations timed session.run calls (stopping early after
--max-seconds, never fewer than 20), each timed with perf_counter_ns. Reports median,
mean, min, p90 and max in microseconds per inference, plus the max abs difference of the
output against reference.json (a sanity check that the file is the right model).
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
NN = ROOT / "tests" / "fixtures" / "nn"


def cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_input(ref):
    if ref is not None:
        i = ref.get("layers_input_index", 0)
        bits = ref["inputs"][i]
        return np.array([[1.0 if c == "1" else 0.0 for c in bits]], dtype=np.float32), i
    rng = np.random.RandomState(10)
    return (rng.random_sample((1, 1024)) < 0.10).astype(np.float32), None


def bench(path, x, warmup, iterations, max_seconds):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    in_name = sess.get_inputs()[0].name
    out_name = sess.get_outputs()[0].name
    feed = {in_name: x}
    for _ in range(warmup):
        y = sess.run([out_name], feed)[0]
    times = []
    deadline = time.perf_counter() + max_seconds
    for i in range(iterations):
        t0 = time.perf_counter_ns()
        y = sess.run([out_name], feed)[0]
        times.append(time.perf_counter_ns() - t0)
        if i >= 19 and time.perf_counter() > deadline:
            break
    us = sorted(t / 1000.0 for t in times)
    return y, {
        "iterations": len(us),
        "median_us": statistics.median(us),
        "mean_us": statistics.fmean(us),
        "min_us": us[0],
        "p90_us": us[min(len(us) - 1, int(0.9 * len(us)))],
        "max_us": us[-1],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=["mlp", "cnn"],
                    help="names in tests/fixtures/nn (NAME.onnx) or paths to .onnx files")
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--max-seconds", type=float, default=5.0, help="time budget per model")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()

    ref_path = NN / "reference.json"
    ref = json.loads(ref_path.read_text()) if ref_path.exists() else None
    x, idx = load_input(ref)

    result = {
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "provider": "CPUExecutionProvider",
        "intra_op_num_threads": 1,
        "inter_op_num_threads": 1,
        "graph_optimization_level": "ORT_ENABLE_ALL",
        "input": {"batch": 1, "dtype": "float32", "ones": int(x.sum()),
                  "reference_index": idx},
        "models": {},
    }
    for m in args.models:
        p = Path(m) if m.endswith(".onnx") else NN / f"{m}.onnx"
        name = p.stem
        y, stats = bench(p, x, args.warmup, args.iterations, args.max_seconds)
        stats["file"] = str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)
        stats["output"] = [float(v) for v in y.reshape(-1)]
        if ref is not None and idx is not None and name in ref:
            stats["max_abs_diff_vs_keras"] = float(
                np.abs(y.reshape(-1) - np.asarray(ref[name][idx], dtype=np.float64)).max())
        result["models"][name] = stats

    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"onnxruntime {result['onnxruntime']} on {result['cpu']} "
          f"(1 intra-op thread, 1 inter-op thread, ORT_ENABLE_ALL), batch 1 float32")
    print(f"{'model':<6} {'iters':>6} {'median µs':>10} {'mean µs':>10} {'min µs':>10} "
          f"{'p90 µs':>10}  {'|y - keras|max':>14}")
    for name, s in result["models"].items():
        d = s.get("max_abs_diff_vs_keras")
        print(f"{name:<6} {s['iterations']:>6} {s['median_us']:>10.1f} {s['mean_us']:>10.1f} "
              f"{s['min_us']:>10.1f} {s['p90_us']:>10.1f}  "
              f"{('%.3g' % d) if d is not None else '-':>14}")


if __name__ == "__main__":
    main()
