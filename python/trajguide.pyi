"""The trajguide robot's preprocessing, networks and guide on numpy arrays.

Every call runs the same Rust as the robot and the CLI, and agrees with them bit for bit.
Bad input raises `trajguide.Error` with the message the CLI prints.
"""

from os import PathLike
from typing import Literal, Optional, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str
SHIPPED_MODELS: list[str]
"""Names of the models shipped in the package: `mlp`, `mlp-f32`, `cnn`, `cnn-f32`."""

Format = Literal["rgb", "bgr", "yuyv", "RGB", "BGR", "YUYV"]
Path = Union[str, PathLike[str]]

class Error(Exception):
    """Bad input to trajguide: the message is the one the CLI prints."""

class Settings(TypedDict):
    blur: int
    threshold: int
    grid: tuple[int, int]
    """(width, height) in cells."""
    roi: Optional[tuple[int, int, int, int]]
    """(x, y, width, height) in pixels, or None for the whole frame."""

class PreprocessorSettings(Settings):
    tree: str

class ModelInfo(TypedDict):
    precision: Literal["int8", "f32"]
    parameters: int
    inputs: int
    outputs: int
    layers: int
    preprocess: Settings
    """The preprocessing the model was trained with (the guide checks and uses it)."""
    tree: str
    """The colour tree it was trained with (for information: any tree may be followed)."""
    provenance: str

class Step(TypedDict):
    wheels_rpm: tuple[float, float]
    """The wheel command (left, right), rpm: what the robot would send."""
    state: str
    """`Following`, `LineLost { since: ... }` or `Stopped(reason)`."""
    transition: Optional[str]
    """The reason of a change of state in this step."""
    sight: Optional[str]
    """Why the frame's grid showed no line (None when it did, or without a new frame)."""
    raw: Optional[tuple[float, float]]
    """The network's outputs (linear, angular), when it ran on this frame."""
    direction: Optional[tuple[float, float]]
    """The steering direction on the unit circle."""
    grid: Optional[npt.NDArray[np.uint8]]
    """The grid steered on, (height, width) of 0 and 1."""
    frame_error: Optional[str]

def read_frame(
    path: Path, width: Optional[int] = None, height: Optional[int] = None
) -> tuple[npt.NDArray[np.uint8], Literal["rgb", "bgr", "yuyv"]]:
    """Reads a frame file as the CLI's file camera does: `.png` and `.jpg`, or raw `.yuyv`,
    `.rgb` and `.bgr` of `width` x `height` pixels. Returns the pixels, (H, W, 3), or
    (H, W, 2) for YUYV, and the format name to pass on."""

class Preprocessor:
    """The robot's preprocessing: Gaussian blur, HSV, the colour tree, and the grid of area
    means binarised at `threshold`.

    `grid` is (width, height) in cells, as the CLI's `--grid WxH`; `roi` is (x, y, width,
    height) in pixels. `tree` is a tree file (its first tree, or the one named `color`);
    without it, the shipped tree of `color` tape (yellow by default)."""

    def __init__(
        self,
        tree: Optional[Path] = None,
        blur: int = 5,
        threshold: int = 127,
        grid: tuple[int, int] = (32, 32),
        roi: Optional[tuple[int, int, int, int]] = None,
        color: Optional[str] = None,
    ) -> None: ...
    def grid(self, frame: npt.NDArray[np.uint8], format: Format = "rgb") -> npt.NDArray[np.uint8]:
        """The (height, width) uint8 grid of 0 and 1 for `frame`: (H, W, 3) RGB or BGR, or
        YUYV as (H, W, 2) or (H, 2W). A C-contiguous frame is read in place; others are
        copied once. Bit-identical to `trajguide preprocess`."""
    @property
    def settings(self) -> PreprocessorSettings: ...

class Model:
    """A trained model: a `.tgm` file, or a shipped model by name, run on the same fast
    engine as on the robot."""

    def __init__(self, path_or_name: Path) -> None: ...
    def infer(self, grid: npt.NDArray[np.uint8]) -> tuple[float, float]:
        """The network's raw outputs (linear, angular) for a grid of 0 and 1 (uint8 or bool), (height,
        width) or flat. As `trajguide model infer`."""
    @property
    def info(self) -> ModelInfo: ...

class Guide:
    """The robot's loop without its devices: preprocessing, line rule, network (or the PID
    baseline), control law and safety on each frame, as `trajguide drive` and `trajguide
    stream` do; the wheel command is returned instead of sent.

    `model` is a Model, a shipped name, a `.tgm` path or "baseline" (default: the shipped
    `mlp`); the preprocessing is the one the model was trained with. `tree` and `color` as
    for Preprocessor; `config` is a robot.json (the CLI's `--config`)."""

    def __init__(
        self,
        model: Union[Model, str, PathLike[str], None] = None,
        tree: Optional[Path] = None,
        config: Optional[Path] = None,
        color: Optional[str] = None,
    ) -> None: ...
    def step(self, frame: npt.NDArray[np.uint8], now_s: float, format: Format = "rgb") -> Step:
        """One step on `frame` taken at `now_s` seconds (which must not go back)."""
