"""Layouts the package accepts, and bad input raised as `trajguide.Error` with the CLI's
message, never a crash of the interpreter."""

import numpy as np
import pytest

import trajguide
from conftest import FIXTURES, REPO


@pytest.fixture(scope="module")
def rr():
    frame, fmt = trajguide.read_frame(FIXTURES / "frames" / "rr_170.png")
    assert fmt == "rgb" and frame.shape == (240, 320, 3)
    return frame


@pytest.fixture(scope="module")
def pre():
    return trajguide.Preprocessor(tree=FIXTURES / "trees" / "rr_line.json")


def test_other_layouts_give_the_same_grid(pre, rr):
    want = pre.grid(rr)
    assert want.sum() > 20
    # BGR as a reversed view (not contiguous: copied once), and a column-major copy.
    assert np.array_equal(pre.grid(rr[..., ::-1], "bgr"), want)
    assert np.array_equal(pre.grid(np.asfortranarray(rr)), want)
    assert np.array_equal(pre.grid(rr, "RGB"), want)


def test_yuyv_as_pairs_or_rows(pre):
    frame, fmt = trajguide.read_frame(FIXTURES / "frames" / "yuyv_rr172_640x480.yuyv", 640, 480)
    assert fmt == "yuyv" and frame.shape == (480, 640, 2)
    assert np.array_equal(pre.grid(frame, "yuyv"), pre.grid(frame.reshape(480, 1280), "yuyv"))


def test_model_info_and_guide_with_a_model_object():
    m = trajguide.Model("mlp")
    info = m.info
    assert info["precision"] == "int8" and info["inputs"] == 1024 and info["outputs"] == 2
    assert info["preprocess"] == {"blur": 5, "threshold": 127, "grid": (32, 32), "roi": None}
    assert info["parameters"] > 100_000
    assert trajguide.Model("mlp-f32").info["precision"] == "f32"
    guide = trajguide.Guide(m, tree=FIXTURES / "trees" / "rr_line.json")
    frame, _ = trajguide.read_frame(FIXTURES / "frames" / "rr_170.png")
    assert guide.step(frame, 0.0)["raw"] is not None


def raises(message, f, *args, **kwargs):
    with pytest.raises(trajguide.Error) as e:
        f(*args, **kwargs)
    assert message in str(e.value), str(e.value)


def test_bad_frames(pre, rr):
    raises("must be a numpy uint8 array; got a numpy array of float64", pre.grid, rr.astype(float))
    raises("must be a numpy uint8 array; got list", pre.grid, [[1, 2, 3]])
    raises("shape (H, W, 3); got (240, 320)", pre.grid, rr[..., 0])
    raises("format `hsv` is not rgb, bgr or yuyv", pre.grid, rr, "hsv")
    raises("(H, W, 2) or (H, 2W); got (3, 5)", pre.grid, np.zeros((3, 5), np.uint8), "yuyv")
    raises("frame:", pre.grid, np.zeros((0, 4, 3), np.uint8))
    # A frame wider than the 4096-pixel rows is worked in strips of grid cells...
    assert pre.grid(np.zeros((40, 5000, 3), np.uint8)).shape == (32, 32)
    # ...unless one cell does not fit.
    wide = trajguide.Preprocessor(grid=(1, 1))
    raises("a grid cell needs 5004 pixels", wide.grid, np.zeros((8, 5000, 3), np.uint8))


def test_bad_settings(tmp_path):
    raises("blur", trajguide.Preprocessor, blur=4)
    raises("grid", trajguide.Preprocessor, grid=(0, 32))
    raises("cannot read", trajguide.Preprocessor, tree=tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    raises("bad.json", trajguide.Preprocessor, tree=bad)
    raises("no tree named `purple`", trajguide.Preprocessor, tree=REPO / "assets" / "trees" / "sim_colors.json", color="purple")
    pre = trajguide.Preprocessor(roi=(0, 0, 400, 10))
    raises("--roi 0,0,400,10 does not fit the 320x240 frame", pre.grid, np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(OverflowError):
        trajguide.Preprocessor(threshold=300)


def test_bad_models_and_grids(tmp_path):
    raises("cannot read", trajguide.Model, tmp_path / "none.tgm")
    junk = tmp_path / "junk.tgm"
    junk.write_bytes(b"not a model at all, but long enough to have a header" * 4)
    raises("junk.tgm", trajguide.Model, junk)
    m = trajguide.Model("cnn")
    raises("the model reads a 32x32 grid", m.infer, np.zeros((16, 16), np.uint8))
    grid = np.zeros((32, 32), np.uint8)
    grid[3, 4] = 2
    raises("cell 100 is 2, expected 0 or 1", m.infer, grid)
    raises("model must be", trajguide.Guide, 3.5)
    # A bool grid is the same grid.
    grid[3, 4] = 1
    assert m.infer(grid.astype(bool)) == m.infer(grid)
    raises("must be a numpy uint8 array; got a numpy array of float32", m.infer, grid.astype(np.float32))


def test_bad_times(rr):
    guide = trajguide.Guide("baseline", tree=FIXTURES / "trees" / "rr_line.json")
    guide.step(rr, 1.0)
    raises("now_s went back: 0.5 s after 1.0 s", guide.step, rr, 0.5)
    raises("now_s is NaN, out of range", guide.step, rr, float("nan"))
    raises("now_s is -1.0, out of range", guide.step, rr, -1.0)
    # The failed steps changed nothing: 1.0 s is still the latest time.
    raises("went back", guide.step, rr, 0.9)
    assert guide.step(rr, 1.1)["state"]
