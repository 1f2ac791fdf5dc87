"""The package agrees bit for bit with OpenCV's reference grids and with the CLI."""

import csv
import json

import numpy as np
import pytest
from PIL import Image

import trajguide
from conftest import FIXTURES

GOLDEN = json.loads((FIXTURES / "golden.json").read_text())["cases"]


def load(case):
    """A golden case's frame, decoded by Pillow or numpy (not by trajguide)."""
    path = FIXTURES / case["frame"]
    w, h = case["width"], case["height"]
    if path.suffix == ".png":
        return np.asarray(Image.open(path).convert("RGB"))
    channels = 2 if case["format"] == "yuyv" else 3
    return np.fromfile(path, dtype=np.uint8).reshape(h, w, channels)


@pytest.mark.parametrize("case", GOLDEN, ids=[c["name"] for c in GOLDEN])
def test_grid_is_opencvs(case):
    pre = trajguide.Preprocessor(
        tree=FIXTURES / case["tree"],
        blur=case["blur"],
        threshold=case["threshold"],
        grid=tuple(case["grid"]),
        roi=tuple(case["roi"]) if case["roi"] else None,
    )
    grid = pre.grid(load(case), case["format"])
    w, h = case["grid"]
    assert grid.shape == (h, w) and grid.dtype == np.uint8
    assert "".join(map(str, grid.ravel())) == case["grid_bits"]


def rows_of(path):
    """A `trajguide preprocess` CSV: {frame name: grid bits}."""
    with path.open() as f:
        rows = list(csv.reader(f))
    frame = rows[0].index("frame")
    return {r[frame]: "".join(r[:frame]) for r in rows[1:]}


def cli_grids(cli, tmp_path, tree, *options):
    """`trajguide preprocess` over every fixture frame: {frame name: grid bits}, and the CSV
    of the PNG frames. A raw frame needs its size, so each goes alone."""
    out = tmp_path / "grids.csv"
    cli("preprocess", "--input", tmp_path / "png", "--tree", tree, "--output", out, *options)
    grids = rows_of(out)
    for path in RAW:
        one = tmp_path / "one.csv"
        w, h = size_of(path)
        cli("preprocess", "--input", path, "--width", w, "--height", h, "--tree", tree, "--output", one, *options)
        grids.update(rows_of(one))
    return grids, out


FRAMES = sorted((FIXTURES / "frames").iterdir())
RAW = [p for p in FRAMES if p.suffix != ".png"]


def size_of(path):
    """The size a raw fixture's name ends with: `..._WxH.yuyv`."""
    w, h = path.stem.rsplit("_", 1)[1].split("x")
    return int(w), int(h)


@pytest.fixture
def png_dir(tmp_path):
    (tmp_path / "png").mkdir()
    for p in FRAMES:
        if p.suffix == ".png":
            (tmp_path / "png" / p.name).symlink_to(p)
    return tmp_path


@pytest.mark.parametrize(
    "tree, options, kwargs",
    [
        ("rr_line.json", [], {}),
        ("magenta.json", ["--blur", "3", "--binarize", "60", "--grid", "24x16"], dict(blur=3, threshold=60, grid=(24, 16))),
        ("rand_d4_full.json", ["--blur", "7", "--roi", "0,8,32,24", "--grid", "16x12"], dict(blur=7, roi=(0, 8, 32, 24), grid=(16, 12))),
    ],
)
def test_grid_is_the_clis_on_every_fixture_frame(cli, png_dir, tree, options, kwargs):
    tree = FIXTURES / "trees" / tree
    expected, _ = cli_grids(cli, png_dir, tree, *options)
    pre = trajguide.Preprocessor(tree=tree, **kwargs)
    assert len(FRAMES) == len(expected) > 60
    for path in FRAMES:
        size = size_of(path) if path in RAW else (None, None)
        frame, fmt = trajguide.read_frame(path, *size)
        got = "".join(map(str, pre.grid(frame, fmt).ravel()))
        assert got == expected[path.name], path.name


@pytest.mark.parametrize("name", trajguide.SHIPPED_MODELS)
def test_infer_is_the_clis(cli, png_dir, name):
    grids, csv_path = cli_grids(cli, png_dir, FIXTURES / "trees" / "rr_line.json")
    grids = rows_of(csv_path)
    pred = png_dir / "pred.csv"
    cli("model", "infer", "--model", name, "--input", csv_path, "--output", pred)
    with pred.open() as f:
        rows = {r["frame"]: r for r in csv.DictReader(f)}
    model = trajguide.Model(name)
    assert len(rows) == len(grids)
    for frame, bits in grids.items():
        grid = np.frombuffer(bits.encode(), dtype=np.uint8) - ord("0")
        linear, angular = model.infer(grid.reshape(32, 32))
        want = rows[frame]
        assert np.float32(linear) == np.float32(want["linear"]), frame
        assert np.float32(angular) == np.float32(want["angular"]), frame


@pytest.mark.parametrize("model", ["mlp", "cnn-f32", "baseline"])
def test_guide_steps_as_stream_does(cli, model):
    frames = sorted((FIXTURES / "frames").glob("rr_*.png"))
    tree = FIXTURES / "trees" / "rr_line.json"
    fps = 10.0
    stdin = b"".join(b"png %d\n" % len(p.read_bytes()) + p.read_bytes() for p in frames)
    out = cli("stream", "--model", model, "--tree", tree, "--fps", fps, stdin=stdin)
    lines = [json.loads(l) for l in out.stdout.decode().splitlines()]
    guide = trajguide.Guide(model, tree=tree)
    assert len(lines) == len(frames) == 21
    moving = 0
    for n, (path, want) in enumerate(zip(frames, lines)):
        got = guide.step(np.asarray(Image.open(path).convert("RGB")), n / fps)
        assert got["state"] == want["state"], n
        assert got["transition"] == want["transition"], n
        assert got["sight"] == want["sight"], n
        assert [np.float32(v) for v in got["wheels_rpm"]] == [np.float32(v) for v in want["wheels_rpm"]], n
        if want["raw"] is None:
            assert got["raw"] is None
        else:
            assert [np.float32(v) for v in got["raw"]] == [np.float32(v) for v in want["raw"]], n
        if want["grid"] is not None:
            assert "".join(map(str, got["grid"].ravel())) == want["grid"], n
        moving += got["wheels_rpm"] != (0.0, 0.0)
    # The racing-robot frames show the line: the guide drives on most of them.
    assert moving >= 10
