#!/usr/bin/env python3
"""Peer for `trajguide train`'s throughput: Keras 3 (JAX backend, CPU) trains the same two
networks (built by nn_reference.py) with the same settings — Adam 1e-4, MSE, batch 32 — for
one epoch on the first N training rows of a dataset CSV, and prints seconds per epoch.

    KERAS_BACKEND=jax python3 tools/scripts/bench_keras_train.py DATA.csv ROWS

(pip install keras==3.15.1 jax==0.10.2 jaxlib==0.10.2 numpy; see nn_reference.py.)
The first epoch includes JAX's compilation, so two epochs are run and the second is timed.
"""
import os
import sys
import time

os.environ["KERAS_BACKEND"] = "jax"
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import keras  # noqa: E402
from nn_reference import build_cnn, build_mlp  # noqa: E402


def main():
    path, rows = sys.argv[1], int(sys.argv[2])
    data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float32, max_rows=rows)
    x, y = data[:, :1024], data[:, 1024:1026]
    y /= np.maximum(np.hypot(y[:, 0], y[:, 1]), 1e-6)[:, None]
    for name, build in [("mlp", build_mlp), ("cnn", build_cnn)]:
        model = build()
        model.compile(optimizer=keras.optimizers.Adam(1e-4), loss="mse")
        times = []
        for _ in range(2):
            t = time.perf_counter()
            model.fit(x, y, batch_size=32, epochs=1, verbose=0, shuffle=True)
            times.append(time.perf_counter() - t)
        print(f"{name}: {len(x)} rows, {times[1]:.1f} s per epoch (first, with compilation: {times[0]:.1f} s)")


if __name__ == "__main__":
    main()
