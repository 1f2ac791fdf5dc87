#!/usr/bin/env python3
"""Generate the Keras reference fixtures for trajguide's neural-network inference.

Run from the repository root (deterministic; about 20 s on 2 cores):

    pip install keras==3.15.1 jax==0.10.2 jaxlib==0.10.2 jax2onnx==0.17.1 \
        h5py==3.16.0 safetensors==0.8.0 onnx==1.23.2 onnxruntime==1.32.0 numpy==2.4.6
    python3 tools/scripts/nn_reference.py
    python3 tools/scripts/nn_reference.py --shapes   # tests/fixtures/nn/shapes/ only

(Python 3.11, Keras 3 on the JAX backend: KERAS_BACKEND is forced to "jax" below.)

It builds the paper's two networks with the exact layer lists below, seeded default
initialisers (keras.utils.set_random_seed(7) before each model), then overwrites, from a
fixed numpy RandomState, every Dense/Conv1D bias with U(-0.1, 0.1) (Keras initialises them
to zero, which would leave bias addition untested) and every BatchNormalization with
gamma ~ U(0.5, 1.5), beta ~ U(-0.2, 0.2), moving_mean ~ U(-0.3, 0.3),
moving_variance ~ U(0.5, 2.0) (epsilon = Keras default 1e-3). No training.

  MLP (409,102 params): Input(1024) -> Dense 300 relu -> Dropout .2 -> Dense 200 relu
      -> BatchNorm -> Dropout .1 -> Dense 200 relu -> Dense 2
  CNN (265,519 params): Input(1024) -> Reshape (1,1024)
      -> Conv1D(307, 3, valid, softsign, channels_first)     (307, 1022)
      -> Dropout .2 -> MaxPooling1D(3) (channels_last: pools the 307 axis, floor) (102, 1022)
      -> Dense 207 -> BatchNorm -> Dropout .1 -> Conv1D(100, 1, softsign)  (102, 100)
      -> Dense 100 -> BatchNorm -> Dropout .2 -> Dropout .2 -> Flatten -> Dense 2

Layer names in Keras are the trajguide names (dense_0, conv_0, bn_0, dropout_0, pool_0,
reshape_0, flatten_0), so the .keras/.h5/summary files and safetensors agree.

What it writes (tests/fixtures/nn/):
  mlp.keras, cnn.keras         Keras 3 native zip (model.save)
  mlp.h5, cnn.h5               legacy HDF5 (model.save("x.h5"))
  mlp.onnx, cnn.onnx           model.export(format="onnx") (Keras 3 JAX backend -> jax2onnx),
                               opset 17, re-saved as ONE self-contained file (jax2onnx puts
                               big tensors in a side .data file), input renamed "input"
                               [batch, 1024], output renamed "output" [batch, 2]
  mlp.safetensors, cnn.safetensors   trajguide format 1: float32 tensors in Keras layouts
                               (<name>.kernel: Dense [in, out], Conv1D [k, in, filters];
                               <name>.bias; <name>.gamma/.beta/.moving_mean/.moving_variance)
                               and metadata trajguide.format = "1", trajguide.arch,
                               trajguide.layers = JSON array of layer descriptors
  reference.json               {"keras", "backend", "jax", "numpy", "input_names",
                               "inputs": ["0101..."], "mlp": [[l, a]], "cnn": [[l, a]],
                               "layers_input_index", "mlp_layers", "cnn_layers",
                               "checks": {...max abs diffs...}}
                               outputs = model(x[i:i+1], training=False) per input (batch 1)
  summary_mlp.txt, summary_cnn.txt   model.summary() text + count_params()
  data_small.csv               p0..p1023,linear,angular; 200 random grids (3-30% ones),
                               targets = the MLP's outputs normalised to unit length

Every file is regenerated from scratch; the outputs, safetensors, ONNX and CSV are
byte-identical across runs with the pinned versions (the .keras zips get fixed entry
timestamps, metadata.json date_saved = "2000-01-01@00:00:00" and config.json's
shared_object_id (a Python id()) renumbered 1, 2, ...; the safetensors headers
are rewritten in a fixed key order, same length and offsets).
"""

import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

os.environ["KERAS_BACKEND"] = "jax"
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np  # noqa: E402

import keras  # noqa: E402
from keras import layers  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "tests" / "fixtures" / "nn"
SEED = 7
EXPECTED_PARAMS = {"mlp": 409_102, "cnn": 265_519}
EPS = 1e-3
OPSET = 17
FIXED_DATE_SAVED = "2000-01-01@00:00:00"  # .keras metadata.json, for reproducible bytes
FULL_VALUES_MAX = 25_000  # per-layer dumps: full values up to this many elements
FIRST_N = 50


# ---------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------

def build_mlp():
    keras.utils.set_random_seed(SEED)
    return keras.Sequential(
        [
            keras.Input((1024,), name="input"),
            layers.Dense(300, activation="relu", name="dense_0"),
            layers.Dropout(0.2, name="dropout_0"),
            layers.Dense(200, activation="relu", name="dense_1"),
            layers.BatchNormalization(epsilon=EPS, name="bn_0"),
            layers.Dropout(0.1, name="dropout_1"),
            layers.Dense(200, activation="relu", name="dense_2"),
            layers.Dense(2, activation="linear", name="dense_3"),
        ],
        name="mlp",
    )


def build_cnn(direct=False):
    """`direct`: the (1, 1024) input straight into the Conv1D, without the Reshape (the same
    weights: a Reshape has none, so the seeded initialisers draw the same values)."""
    keras.utils.set_random_seed(SEED)
    head = ([keras.Input((1, 1024), name="input")] if direct else
            [keras.Input((1024,), name="input"), layers.Reshape((1, 1024), name="reshape_0")])
    return keras.Sequential(
        head + [
            layers.Conv1D(307, 3, padding="valid", activation="softsign",
                          data_format="channels_first", name="conv_0"),
            layers.Dropout(0.2, name="dropout_0"),
            layers.MaxPooling1D(pool_size=3, name="pool_0"),
            layers.Dense(207, activation="linear", name="dense_0"),
            layers.BatchNormalization(epsilon=EPS, name="bn_0"),
            layers.Dropout(0.1, name="dropout_1"),
            layers.Conv1D(100, 1, activation="softsign", name="conv_1"),
            layers.Dense(100, activation="linear", name="dense_1"),
            layers.BatchNormalization(epsilon=EPS, name="bn_1"),
            layers.Dropout(0.2, name="dropout_2"),
            layers.Dropout(0.2, name="dropout_3"),
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, activation="linear", name="dense_2"),
        ],
        name="cnn_1x1024" if direct else "cnn",
    )


def perturb(model, rng):
    """Non-zero biases and non-trivial BatchNorm statistics (deterministic)."""
    for layer in model.layers:
        if isinstance(layer, (layers.Dense, layers.Conv1D)):
            b = layer.bias
            b.assign(rng.uniform(-0.1, 0.1, b.shape).astype(np.float32))
        elif isinstance(layer, layers.BatchNormalization):
            n = layer.gamma.shape
            layer.gamma.assign(rng.uniform(0.5, 1.5, n).astype(np.float32))
            layer.beta.assign(rng.uniform(-0.2, 0.2, n).astype(np.float32))
            layer.moving_mean.assign(rng.uniform(-0.3, 0.3, n).astype(np.float32))
            layer.moving_variance.assign(rng.uniform(0.5, 2.0, n).astype(np.float32))


def act_name(layer):
    a = keras.activations.serialize(layer.activation)
    a = a if isinstance(a, str) else a.get("config", {}).get("name", a)
    assert a in ("relu", "softsign", "linear"), a
    return a


def descriptors_and_tensors(model):
    """trajguide layer descriptors + float32 tensors, straight from the Keras layer list."""
    desc, tensors = [], {}
    for layer in model.layers:
        if isinstance(layer, layers.Dense):
            desc.append({"type": "dense", "name": layer.name, "activation": act_name(layer)})
            tensors[f"{layer.name}.kernel"] = np.asarray(layer.kernel, dtype=np.float32)
            tensors[f"{layer.name}.bias"] = np.asarray(layer.bias, dtype=np.float32)
        elif isinstance(layer, layers.Conv1D):
            assert layer.padding == "valid" and tuple(layer.strides) == (1,)
            assert tuple(layer.dilation_rate) == (1,) and layer.groups == 1
            desc.append({"type": "conv1d", "name": layer.name, "activation": act_name(layer),
                         "data_format": layer.data_format})
            tensors[f"{layer.name}.kernel"] = np.asarray(layer.kernel, dtype=np.float32)
            tensors[f"{layer.name}.bias"] = np.asarray(layer.bias, dtype=np.float32)
        elif isinstance(layer, layers.MaxPooling1D):
            assert layer.data_format == "channels_last" and layer.padding == "valid"
            assert tuple(layer.strides) == tuple(layer.pool_size)
            desc.append({"type": "maxpool", "pool": int(layer.pool_size[0]), "axis": 0})
        elif isinstance(layer, layers.BatchNormalization):
            assert layer.axis in (-1, [-1]) or layer.axis == len(layer.input.shape) - 1
            assert layer.center and layer.scale
            desc.append({"type": "batchnorm", "name": layer.name, "epsilon": float(layer.epsilon)})
            for w in ("gamma", "beta", "moving_mean", "moving_variance"):
                tensors[f"{layer.name}.{w}"] = np.asarray(getattr(layer, w), dtype=np.float32)
        elif isinstance(layer, layers.Flatten):
            desc.append({"type": "flatten"})
        elif isinstance(layer, layers.Dropout):
            desc.append({"type": "dropout", "rate": float(layer.rate)})
        elif isinstance(layer, layers.Reshape):
            desc.append({"type": "reshape", "shape": [int(d) for d in layer.target_shape]})
        else:
            raise TypeError(f"unsupported layer {layer!r}")
    return desc, tensors


# ---------------------------------------------------------------------------
# Independent float64 numpy forward pass from (descriptors, tensors)
# ---------------------------------------------------------------------------

ACT = {
    "relu": lambda x: np.maximum(x, 0.0),
    "softsign": lambda x: x / (1.0 + np.abs(x)),
    "linear": lambda x: x,
}


def numpy_forward(desc, tensors, x, trace=None):
    """x: (1024,) -> (2,), float64; mirrors the descriptor semantics Rust implements."""
    t = {k: v.astype(np.float64) for k, v in tensors.items()}
    a = np.asarray(x, dtype=np.float64)
    for d in desc:
        ty = d["type"]
        if ty == "dense":  # last axis
            a = ACT[d["activation"]](a @ t[d["name"] + ".kernel"] + t[d["name"] + ".bias"])
        elif ty == "conv1d":
            k = t[d["name"] + ".kernel"]  # [ks, cin, f]
            ks = k.shape[0]
            # channels_last view: (steps, cin)
            xl = a.T if d["data_format"] == "channels_first" else a
            steps = xl.shape[0] - ks + 1
            y = np.zeros((steps, k.shape[2]))
            for j in range(ks):
                y += xl[j:j + steps] @ k[j]
            y = ACT[d["activation"]](y + t[d["name"] + ".bias"])
            a = y.T if d["data_format"] == "channels_first" else y
        elif ty == "maxpool":
            assert d["axis"] == 0
            p = d["pool"]
            r = a.shape[0] // p
            a = a[: r * p].reshape(r, p, a.shape[1]).max(axis=1)
        elif ty == "batchnorm":
            n = d["name"]
            a = (a - t[n + ".moving_mean"]) / np.sqrt(t[n + ".moving_variance"] + d["epsilon"]) \
                * t[n + ".gamma"] + t[n + ".beta"]
        elif ty == "flatten":
            a = a.reshape(-1)
        elif ty == "reshape":
            a = a.reshape(d["shape"])
        elif ty == "dropout":
            continue
        if trace is not None:
            trace.append(a.copy())
    return a


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------

def bits_str(v):
    return "".join("1" if b else "0" for b in np.asarray(v).reshape(-1))


def make_inputs():
    rng = np.random.RandomState(20240607)
    names, grids = [], []

    def add(name, g):
        names.append(name)
        grids.append(np.asarray(g, dtype=np.float32).reshape(1024))

    add("zeros", np.zeros(1024))
    add("ones", np.ones(1024))
    for pos in (0, 1, 511, 1023):
        g = np.zeros(1024)
        g[pos] = 1
        add(f"bit_{pos}", g)
    yy, xx = np.mgrid[0:32, 0:32]
    add("checkerboard_32x32", (yy + xx) % 2)
    add("top_row_32x32", yy == 0)
    add("left_col_32x32", xx == 0)
    for dens in (0.02, 0.05, 0.10, 0.20, 0.40):
        for i in range(11):
            add(f"random_{dens:.2f}_{i}", rng.random_sample(1024) < dens)
    assert len(names) == 64
    return names, np.stack(grids)


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------

def f(x):
    return float(np.float32(x))  # exact float32 value; json writes repr (round-trips)


def f32s(x):
    """Shortest decimal that parses (as f32) back to this float32; keeps the dumps small."""
    return float(str(np.float32(x)))


def layer_dump(name, kind, arr):
    arr = np.asarray(arr, dtype=np.float32)
    flat = arr.reshape(-1)
    d = {
        "name": name,
        "type": kind,
        "shape": list(arr.shape),
        "sum": float(flat.astype(np.float64).sum()),
        "sum_abs": float(np.abs(flat.astype(np.float64)).sum()),
        "first": [f32s(v) for v in flat[:FIRST_N]],
    }
    if flat.size <= FULL_VALUES_MAX:
        d["values"] = [f32s(v) for v in flat]
    elif arr.ndim == 2:
        d["row_sums"] = [float(v) for v in arr.astype(np.float64).sum(axis=1)]
    return d


def per_layer(model, x1):
    """Outputs of each non-dropout layer for one input (batch 1), Keras inference mode."""
    inner = [l for l in model.layers if not isinstance(l, layers.Dropout)]
    probe = keras.Model(model.inputs[0], [l.output for l in inner])
    outs = probe(x1[None, :], training=False)
    return [layer_dump(l.name, type(l).__name__, np.asarray(o)[0]) for l, o in zip(inner, outs)]


def keras_outputs(model, X):
    """Batch-1 calls, the way trajguide runs the network (one frame at a time)."""
    return np.concatenate([np.asarray(model(X[i:i + 1], training=False)) for i in range(len(X))])


def summary_text(model):
    buf = []
    model.summary(print_fn=lambda s, *a, **k: buf.append(s))
    txt = "\n".join(buf).rstrip("\n") + "\n"
    txt += f"count_params() = {model.count_params()}\n"
    return txt


def normalise_keras_zip(path):
    """Make the .keras zip byte-reproducible: fixed entry timestamps, a fixed metadata.json
    date_saved (Keras writes the wall-clock time into both) and renumbered shared_object_id."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        entries = [(i.filename, i.compress_type, z.read(i.filename)) for i in z.infolist()]
    tmp = path.with_suffix(".keras.tmp")
    with zipfile.ZipFile(tmp, "w") as z:
        for name, ctype, data in entries:
            if name == "metadata.json":
                meta = json.loads(data)
                meta["date_saved"] = FIXED_DATE_SAVED
                data = json.dumps(meta).encode()
            elif name == "config.json":
                # shared_object_id is Python's id() of a shared object (a memory address):
                # renumber consistently, in order of first appearance.
                ids = {}
                data = re.sub(
                    rb'"shared_object_id": (\d+)',
                    lambda m: b'"shared_object_id": %d' % ids.setdefault(m.group(1), len(ids) + 1),
                    data)
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = ctype
            info.external_attr = 0o644 << 16
            z.writestr(info, data)
    os.replace(tmp, path)


def canonicalise_safetensors_header(path):
    """safetensors' Rust writer emits the header maps in hash order, so two runs differ
    byte-wise; rewrite the same header (same length, same offsets) in a fixed order:
    __metadata__ first with sorted keys, then the tensors by data offset."""
    import struct

    b = bytearray(path.read_bytes())
    (n,) = struct.unpack("<Q", b[:8])
    h = json.loads(b[8:8 + n])
    meta = h.pop("__metadata__", None)
    out = {}
    if meta is not None:
        out["__metadata__"] = {k: meta[k] for k in sorted(meta)}
    for k in sorted(h, key=lambda k: (h[k]["data_offsets"][0], k)):
        out[k] = {"dtype": h[k]["dtype"], "shape": h[k]["shape"],
                  "data_offsets": h[k]["data_offsets"]}
    new = json.dumps(out, separators=(",", ":"), ensure_ascii=False).encode()
    assert len(new) <= n, (len(new), n)
    b[8:8 + n] = new + b" " * (n - len(new))
    path.write_bytes(bytes(b))
    os.chmod(path, 0o644)  # the writer creates it 0600


def export_onnx(model, path):
    import onnx

    tmp = Path(tempfile.mkdtemp(prefix="trajguide_onnx_"))
    try:
        raw = tmp / "model.onnx"
        model.export(str(raw), format="onnx", opset_version=OPSET, verbose=False)
        m = onnx.load(str(raw), load_external_data=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    g = m.graph
    assert len(g.input) == 1 and len(g.output) == 1
    renames = {g.input[0].name: "input", g.output[0].name: "output"}
    for node in g.node:
        node.input[:] = [renames.get(n, n) for n in node.input]
        node.output[:] = [renames.get(n, n) for n in node.output]
    g.input[0].name = "input"
    g.output[0].name = "output"
    g.name = model.name
    m.doc_string = f"trajguide {model.name}: Keras {keras.__version__} model.export (jax2onnx)"
    onnx.checker.check_model(m, full_check=True)
    onnx.save_model(m, str(path), save_as_external_data=False)
    return m


def ort_outputs(path, X):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return np.concatenate([s.run(["output"], {"input": X[i:i + 1]})[0] for i in range(len(X))])


def write_reference(path, ref):
    """JSON with one input/output per line (readable diffs, modest size)."""
    def arr_lines(key, items):
        return f'  "{key}": [\n' + ",\n".join("    " + json.dumps(i) for i in items) + "\n  ]"

    parts = []
    for k, v in ref.items():
        if k in ("inputs", "input_names", "mlp", "cnn", "mlp_layers", "cnn_layers"):
            parts.append(arr_lines(k, v))
        else:
            parts.append(f"  {json.dumps(k)}: {json.dumps(v)}")
    path.write_text("{\n" + ",\n".join(parts) + "\n}\n")


# ---------------------------------------------------------------------------

def main():
    import jax
    import onnx
    import onnxruntime
    import safetensors
    from safetensors.numpy import save_file, load_file

    OUT.mkdir(parents=True, exist_ok=True)
    names, X = make_inputs()
    li = names.index("random_0.10_0")
    rng = np.random.RandomState(12345)

    ref = {
        "keras": keras.__version__,
        "backend": keras.backend.backend(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "seed": SEED,
        "grid": [32, 32],
        "input_names": names,
        "inputs": [bits_str(x) for x in X],
    }
    checks = {}
    models = {}
    for arch, build in (("mlp", build_mlp), ("cnn", build_cnn)):
        model = build()
        perturb(model, rng)
        n = model.count_params()
        print(f"{arch}: count_params() = {n}")
        assert n == EXPECTED_PARAMS[arch], (arch, n)
        models[arch] = model

        y = keras_outputs(model, X)
        ref[arch] = [[f(v) for v in row] for row in y]
        ref[f"{arch}_layers"] = per_layer(model, X[li])

        (OUT / f"summary_{arch}.txt").write_text(summary_text(model))

        # Keras native + legacy HDF5, with reload checks.
        for ext in ("keras", "h5"):
            p = OUT / f"{arch}.{ext}"
            model.save(str(p))
            if ext == "keras":
                normalise_keras_zip(p)
            re = keras.models.load_model(str(p))
            d = float(np.abs(keras_outputs(re, X) - y).max())
            checks[f"{arch}.{ext}_reload_max_abs_diff"] = d
            assert d == 0.0, (p, d)

        # safetensors in trajguide format 1.
        desc, tensors = descriptors_and_tensors(model)
        meta = {
            "trajguide.format": "1",
            "trajguide.arch": arch,
            "trajguide.layers": json.dumps(desc, separators=(",", ":")),
        }
        st = OUT / f"{arch}.safetensors"
        save_file(tensors, str(st), metadata=meta)
        canonicalise_safetensors_header(st)
        back = load_file(str(st))
        assert sorted(back) == sorted(tensors)
        n_st = sum(v.size for v in back.values())
        assert n_st == n, (n_st, n)

        # Independent float64 forward from the safetensors contents.
        y64 = np.stack([numpy_forward(desc, back, x) for x in X])
        checks[f"{arch}_numpy_f64_vs_keras_max_abs_diff"] = float(np.abs(y64 - y).max())
        trace = []
        numpy_forward(desc, back, X[li], trace)
        kl = ref[f"{arch}_layers"]
        non_drop = trace  # numpy_forward records every non-dropout layer
        assert len(non_drop) == len(kl)
        worst = 0.0
        for t, entry in zip(non_drop, kl):
            assert list(t.shape) == entry["shape"], (arch, entry["name"], t.shape, entry["shape"])
            first = np.asarray(entry["first"])
            worst = max(worst, float(np.abs(t.reshape(-1)[: len(first)] - first).max()))
        checks[f"{arch}_layers_numpy_f64_vs_keras_first50_max_abs_diff"] = worst

        # Batch-64 vs batch-1 Keras outputs (XLA's own float noise).
        yb = np.asarray(model(X, training=False))
        checks[f"{arch}_keras_batch64_vs_batch1_max_abs_diff"] = float(np.abs(yb - y).max())

        # ONNX via Keras export (jax2onnx) and onnxruntime check.
        op = OUT / f"{arch}.onnx"
        export_onnx(model, op)
        yo = ort_outputs(op, X)
        d = float(np.abs(yo - y).max())
        checks[f"{arch}_onnxruntime_vs_keras_max_abs_diff"] = d
        assert d < 1e-4, d

    ref["layers_note"] = (
        "mlp_layers/cnn_layers: output of every non-dropout layer for inputs[layers_input_index]"
        " (batch dim dropped), row-major; values/first are the shortest decimals that parse as"
        " f32 to the Keras float32 value; values only when <= %d elements, otherwise row_sums"
        " (float64 sums of each row) for 2-D tensors; sum/sum_abs are float64 over all elements."
        " mlp/cnn outputs are the exact float32 values written as float64 reprs." % FULL_VALUES_MAX)
    ref["layers_input_index"] = li
    ref["layers_input_name"] = names[li]
    ref["checks"] = checks
    ref["versions"] = {
        "python": sys.version.split()[0],
        "keras": keras.__version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": onnxruntime.__version__,
        "safetensors": safetensors.__version__,
    }
    # reorder so the small keys come first, the big per-layer dumps last
    order = ["keras", "backend", "jax", "numpy", "seed", "grid", "versions", "checks",
             "layers_note", "layers_input_index", "layers_input_name", "input_names", "inputs", "mlp", "cnn",
             "mlp_layers", "cnn_layers"]
    write_reference(OUT / "reference.json", {k: ref[k] for k in order})

    # Small dataset: random grids, targets = MLP outputs normalised to unit length.
    drng = np.random.RandomState(777)
    dens = drng.uniform(0.03, 0.30, 200)
    G = (drng.random_sample((200, 1024)) < dens[:, None]).astype(np.float32)
    Y = np.asarray(models["mlp"](G, training=False), dtype=np.float64)
    Y = Y / np.linalg.norm(Y, axis=1, keepdims=True)
    lines = [",".join([f"p{i}" for i in range(1024)] + ["linear", "angular"])]
    for g, yv in zip(G, Y):
        lines.append(",".join(["1" if b else "0" for b in g] + [repr(float(v)) for v in yv]))
    (OUT / "data_small.csv").write_text("\n".join(lines) + "\n")

    for k, v in checks.items():
        print(f"  {k}: {v:.3g}")
    for p in sorted(OUT.iterdir()):
        print(f"  {p.relative_to(ROOT)}  {p.stat().st_size} bytes")


# ---------------------------------------------------------------------------
# Input shapes (--shapes): tests/fixtures/nn/shapes/, written apart from the fixtures above so
# that adding models here can never change those files' bytes.
# ---------------------------------------------------------------------------

SHAPES_OUT = OUT / "shapes"


def shape_models():
    """Small models, one per input shape and way in; (name, build, input shape)."""
    def seq(name, shape, body):
        def build():
            keras.utils.set_random_seed(SEED)
            return keras.Sequential([keras.Input(shape, name="input")] + body(), name=name)
        return name, build, shape

    return [
        seq("conv_cf_1x1024", (1, 1024), lambda: [
            layers.Conv1D(4, 3, activation="relu", data_format="channels_first", name="conv_0"),
            layers.MaxPooling1D(pool_size=2, name="pool_0"),
            layers.Dense(3, activation="relu", name="dense_0"),
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, name="dense_1"),
        ]),
        seq("conv_cl_1024x1", (1024, 1), lambda: [
            layers.Conv1D(2, 3, activation="softsign", name="conv_0"),
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, name="dense_0"),
        ]),
        seq("flat_1024x1", (1024, 1), lambda: [
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, name="dense_0"),
        ]),
        seq("grid_32x32", (32, 32), lambda: [
            layers.Flatten(name="flatten_0"),
            layers.Dense(4, activation="relu", name="dense_0"),
            layers.BatchNormalization(epsilon=EPS, name="bn_0"),
            layers.Dense(2, name="dense_1"),
        ]),
        seq("grid_32x32_conv", (32, 32), lambda: [
            layers.Reshape((1, 1024), name="reshape_0"),
            layers.Conv1D(2, 4, activation="softsign", data_format="channels_first",
                          name="conv_0"),
            layers.MaxPooling1D(pool_size=2, name="pool_0"),
            layers.Dense(2, activation="relu", name="dense_0"),
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, name="dense_1"),
        ]),
        seq("grid_32x32x1", (32, 32, 1), lambda: [
            layers.Flatten(name="flatten_0"),
            layers.Dense(2, name="dense_0"),
        ]),
    ]


def ort_outputs_shaped(path, X):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return np.concatenate([s.run(["output"], {"input": X[i:i + 1]})[0] for i in range(len(X))])


def shapes_main():
    """The paper's CNN with a (1, 1024) input (.keras, .h5; the same weights as cnn.*) and the
    small models of shape_models() (.keras, .h5, .onnx), with Keras's outputs for the 64
    reference inputs reshaped to each model's input shape, in shapes/reference.json:
    {"note", "models": {name: {"input_shape", "files", "outputs": [[l, a]]}}, "checks"}."""
    SHAPES_OUT.mkdir(parents=True, exist_ok=True)
    _, X = make_inputs()
    models, checks = {}, {}

    # The CNN: weights copied from cnn.* (built and perturbed exactly as main() does).
    rng = np.random.RandomState(12345)
    perturb(build_mlp(), rng)
    cnn = build_cnn()
    perturb(cnn, rng)
    direct = build_cnn(direct=True)
    direct.set_weights(cnn.get_weights())
    assert direct.count_params() == EXPECTED_PARAMS["cnn"]
    y_ref = keras_outputs(cnn, X)
    entries = [("cnn_1x1024", direct, (1, 1024), ("keras", "h5"))]
    checks["cnn_1x1024_vs_cnn_max_abs_diff"] = None

    srng = np.random.RandomState(4242)
    for name, build, shape in shape_models():
        m = build()
        perturb(m, srng)
        entries.append((name, m, shape, ("keras", "h5", "onnx")))

    for name, model, shape, exts in entries:
        Xs = X.reshape((len(X),) + tuple(shape))
        y = keras_outputs(model, Xs)
        if name == "cnn_1x1024":
            d = float(np.abs(y - y_ref).max())
            checks["cnn_1x1024_vs_cnn_max_abs_diff"] = d
            assert d < 1e-6, d
        files = []
        for ext in exts:
            p = SHAPES_OUT / f"{name}.{ext}"
            files.append(p.name)
            if ext == "onnx":
                export_onnx(model, p)
                d = float(np.abs(ort_outputs_shaped(p, Xs) - y).max())
                checks[f"{name}_onnxruntime_vs_keras_max_abs_diff"] = d
                assert d < 1e-4, (name, d)
                continue
            model.save(str(p))
            if ext == "keras":
                normalise_keras_zip(p)
            back = keras.models.load_model(str(p))
            d = float(np.abs(keras_outputs(back, Xs) - y).max())
            assert d == 0.0, (p, d)
        models[name] = {
            "input_shape": list(shape),
            "params": int(model.count_params()),
            "files": files,
            "outputs": [[f(v) for v in row] for row in y],
        }
        print(f"{name}: input {shape}, {model.count_params()} params")

    ref = {
        "note": "Keras outputs (batch 1, training=False) of each model for the 64 inputs of "
                "../reference.json, each reshaped (row-major) to the model's input shape; "
                "written by tools/scripts/nn_reference.py --shapes",
        "keras": keras.__version__,
        "checks": checks,
        "models": models,
    }
    (SHAPES_OUT / "reference.json").write_text(json.dumps(ref, indent=1) + "\n")
    for k, v in checks.items():
        print(f"  {k}: {v:.3g}")
    for p in sorted(SHAPES_OUT.iterdir()):
        print(f"  {p.relative_to(ROOT)}  {p.stat().st_size} bytes")


if __name__ == "__main__":
    if sys.argv[1:] == ["--shapes"]:
        shapes_main()
    else:
        main()
