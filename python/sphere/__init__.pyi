"""Type stubs of the sphere package (the native module sphere._sphere)."""

import os
from typing import Any, Literal, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

PathLike = Union[str, os.PathLike[str]]
#: A KITTI ``calib.txt`` path, or a dict of 3x4 matrices ``P2``, ``Tr`` (velodyne ->
#: cam0; 3x4 or 4x4) and optionally ``P0``, ``P1``, ``P3`` (``P3`` for stereo).
Calib = Union[PathLike, Mapping[str, npt.ArrayLike]]
Backend = Literal["auto", "gpu", "cpu"]

DEMO_SEQUENCE: str
"""The embedded demo sequence's name ("00")."""
HAS_EMBEDDED_MODEL: bool
"""Whether this build carries the default model (``Engine(weights=None)``)."""

class SphereError(RuntimeError):
    """An error from the engine (device, weights, dataset files), with its message."""

class Frame:
    """One frame ready for :meth:`Engine.run`, read by the engine's loader."""

    @property
    def sequence(self) -> Optional[str]: ...
    @property
    def frame(self) -> Optional[int]: ...
    @property
    def images(self) -> list[Optional[npt.NDArray[np.uint8]]]:
        """Per frame offset (current first): uint8 (H, W, 3), or None before the sequence start."""
    @property
    def points(self) -> Optional[npt.NDArray[np.float32]]:
        """The depth source's points, float32 (N, 4) in the current LiDAR frame, or None."""
    @property
    def calib(self) -> dict[str, npt.NDArray[np.float64]]:
        """P0..P3 and Tr as 3x4 float64 matrices."""
    @property
    def poses(self) -> list[Optional[npt.NDArray[np.float64]]]:
        """Per view, its frame's pose (cam0 -> world), 4x4 float64, or None."""

class FrameLoader:
    """Reads frames of a dataset exactly as ``sphere complete`` does."""

    def __init__(
        self,
        root: PathLike,
        sequences: Optional[Sequence[str]] = None,
        dataset: Optional[Literal["semantickitti", "kitti360"]] = None,
        depth: Optional[str] = None,
        frames: Optional[Sequence[int]] = None,
        backend: Backend = "auto",
        adapter: Optional[str] = None,
    ) -> None:
        """``root``: SemanticKITTI (ROOT/sequences/SS) or SSCBench-KITTI-360 layout.
        ``depth``: None (stereo where right images exist), "stereo", "velodyne",
        "none" or a pseudo-LiDAR folder. ``frames``: temporal offsets (``Engine.frames``),
        default ``[0]``."""
    @property
    def sequences(self) -> list[str]: ...
    @property
    def depth(self) -> str: ...
    @property
    def dataset(self) -> str: ...
    def frames(self, sequence: str, all_frames: bool = False) -> list[int]:
        """The frames ``sphere complete`` visits: those with voxel ground truth, or all."""
    def load(self, sequence: str, frame: int) -> Frame: ...

def load_frame(
    root: PathLike,
    sequence: str,
    frame: int,
    dataset: Optional[Literal["semantickitti", "kitti360"]] = None,
    depth: Optional[str] = None,
    frames: Optional[Sequence[int]] = None,
    backend: Backend = "auto",
    adapter: Optional[str] = None,
) -> Frame:
    """One frame of a dataset, read as ``sphere complete`` reads it."""

class Prediction:
    """One frame's completion; its arrays own the engine's buffers."""

    @property
    def labels(self) -> npt.NDArray[np.uint8]:
        """Class per voxel, (256, 256, 32): x forward, y left, z up."""
    @property
    def logits(self) -> Optional[npt.NDArray[np.float32]]:
        """V_SSC (N, Xo, Yo, Zo) when the engine was built with ``logits=True``."""
    @property
    def anchors(self) -> npt.NDArray[np.uint32]:
        """Anchor indices into the feature grid (flat), by descending similarity."""
    @property
    def anchor_scores(self) -> npt.NDArray[np.float32]: ...
    @property
    def gaussians(self) -> dict[str, npt.NDArray[Any]]:
        """mean (K, 3) m, scale (K, 3) m, rotation (K, 4) wxyz, opacity (K,), class (K,)."""
    @property
    def fov_mask(self) -> npt.NDArray[np.uint8]:
        """1 where a feature voxel is inside the camera's view (feature grid)."""
    @property
    def timings(self) -> dict[str, float]:
        """Seconds per stage and ``total``."""
    def save(self, path: PathLike, dataset: str = "semantickitti") -> None:
        """Writes a SemanticKITTI ``.label`` (uint16 raw ids), as ``sphere complete``."""

class Engine:
    """A SPHERE model on a backend; build once, then :meth:`run` per frame."""

    def __init__(
        self,
        weights: Optional[PathLike] = None,
        config: Optional[str] = None,
        backend: Backend = "auto",
        precision: Literal["f32", "f16"] = "f32",
        adapter: Optional[str] = None,
        frames: Optional[Sequence[int]] = None,
        anchors: Optional[int] = None,
        gaussians: bool = True,
        logits: bool = False,
    ) -> None: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def frames(self) -> list[int]: ...
    @property
    def backend(self) -> str: ...
    @property
    def images_encoded(self) -> int: ...
    def run(
        self,
        frame: Optional[Frame] = None,
        *,
        images: Union[None, npt.NDArray[np.uint8], Sequence[Optional[npt.NDArray[np.uint8]]]] = None,
        calib: Optional[Calib] = None,
        poses: Optional[Sequence[Optional[npt.ArrayLike]]] = None,
        points: Optional[npt.NDArray[np.float32]] = None,
        depth: Union[None, npt.NDArray[np.uint16], npt.NDArray[np.float32]] = None,
        right: Optional[npt.NDArray[np.uint8]] = None,
    ) -> Prediction:
        """Completes one frame: a :class:`Frame`, or ``images`` (one per ``frames``
        offset) with ``calib``, ``poses`` (past frames) and at most one depth source:
        ``points`` (N, 4), ``depth`` (H, W; uint16 = metres x 256, or float32 metres)
        or ``right`` (the right image, matched by the built-in stereo)."""

def evaluate(
    gt_root: PathLike,
    pred_root: Optional[PathLike] = None,
    sequences: Optional[Sequence[str]] = None,
    split: Optional[Literal["train", "val", "test"]] = None,
    dataset: Optional[Literal["semantickitti", "kitti360"]] = None,
) -> dict[str, Any]:
    """The official completion metrics: the dict ``sphere eval`` writes as scores.json."""

def stereo(
    left: npt.NDArray[np.uint8],
    right: npt.NDArray[np.uint8],
    calib: Calib,
    preset: Literal["depth", "points"] = "depth",
    backend: Backend = "auto",
    adapter: Optional[str] = None,
) -> npt.NDArray[np.float32]:
    """Depth of the left image in metres (0 = none), float32 (H, W)."""

def render(
    prediction: Union[None, Prediction, npt.NDArray[np.uint8]] = None,
    *,
    view: Literal["scene", "bev", "slice", "image"] = "scene",
    mode: Literal["prediction", "ground-truth", "side-by-side", "error"] = "prediction",
    gt: Union[None, PathLike, npt.NDArray[np.uint8]] = None,
    image: Optional[npt.NDArray[np.uint8]] = None,
    calib: Optional[Calib] = None,
    dataset: str = "semantickitti",
    width: int = 1280,
    height: int = 720,
    anchors: bool = False,
    gaussians: bool = False,
    sigma: float = 1.0,
    fov: bool = False,
    frustum: bool = False,
    hide: Sequence[str] = (),
    flat: bool = False,
    yaw: Optional[float] = None,
    pitch: Optional[float] = None,
    distance: Optional[float] = None,
    top: bool = False,
    slice_z: int = 4,
    backend: Backend = "auto",
    adapter: Optional[str] = None,
) -> npt.NDArray[np.uint8]:
    """A picture (H, W, 3) of a result, as ``sphere render`` draws it."""

def write_demo(root: PathLike) -> "os.PathLike[str]":
    """Writes the embedded demo sequence (SemanticKITTI layout) under ``root``; returns it as a pathlib.Path."""

def classes(dataset: str = "semantickitti") -> list[str]:
    """Class names by class index (0 = "empty")."""

def palette(dataset: str = "semantickitti") -> npt.NDArray[np.uint8]:
    """Class colours, uint8 (N, 3)."""
