"""Training / evaluation data: SemanticKITTI-layout sequences (tools/synth output).

Ground truth (SPEC section 6, the official completion rule): raw ids of
voxels/NNNNNN.label mapped through learning_map of semantic-kitti.yaml; raw 0 -> 0
(empty), any other raw id whose class is 0 -> 255 (ignored); voxels set in
voxels/NNNNNN.invalid -> 255.
"""
from __future__ import annotations

import glob
import os
import sys
from typing import Dict, List, Tuple

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "tools", "reference"))

from sphere_ref import geometry  # noqa: E402
from sphere_ref.kitti import read_image, read_points  # noqa: E402
from sphere_ref.model import normalize_image  # noqa: E402

YAML = os.environ.get("SPHERE_YAML", os.path.join(
    ROOT, "..", "shared", "data", "semantickitti", "semantic-kitti.yaml"))
OUT_GRID = (256, 256, 32)


def read_yaml_map(path: str, key: str) -> Dict[int, int]:
    """The `key:` block of semantic-kitti.yaml as {int: int} (no yaml dependency)."""
    out: Dict[int, int] = {}
    inside = False
    with open(path) as f:
        for line in f:
            s = line.split("#", 1)[0].rstrip()
            if not s:
                continue
            if not line[0].isspace():
                inside = s.strip() == f"{key}:"
                continue
            if inside:
                k, v = s.split(":")
                out[int(k)] = int(v)
    return out


def completion_lut(path: str = YAML) -> np.ndarray:
    lm = read_yaml_map(path, "learning_map")
    lut = np.full(65536, 255, dtype=np.uint8)
    for k, v in lm.items():
        lut[k] = v if (v != 0 or k == 0) else (0 if k == 0 else 255)
    lut[0] = 0
    return lut


def learning_map_inv(path: str = YAML) -> Dict[int, int]:
    return read_yaml_map(path, "learning_map_inv")


def unpack_bits(path: str) -> np.ndarray:
    return np.unpackbits(np.fromfile(path, dtype=np.uint8), bitorder="big").astype(bool)


def load_gt(seq: str, frame: int, lut: np.ndarray) -> np.ndarray:
    """uint8 [256, 256, 32] classes with 255 = ignored."""
    raw = np.fromfile(os.path.join(seq, "voxels", f"{frame:06d}.label"), dtype=np.uint16)
    gt = lut[raw]
    inv = os.path.join(seq, "voxels", f"{frame:06d}.invalid")
    if os.path.exists(inv):
        gt[unpack_bits(inv)] = 255
    return gt.reshape(OUT_GRID)


def list_frames(root: str) -> List[Tuple[str, int]]:
    """[(sequence dir, frame)] for every frame with image_2, velodyne and a label."""
    out = []
    for seq in sorted(glob.glob(os.path.join(root, "sequences", "*"))):
        if not os.path.exists(os.path.join(seq, "poses.txt")):
            continue
        for p in sorted(glob.glob(os.path.join(seq, "voxels", "*.label"))):
            fr = int(os.path.basename(p)[:6])
            if (os.path.exists(os.path.join(seq, "image_2", f"{fr:06d}.png"))
                    and os.path.exists(os.path.join(seq, "velodyne", f"{fr:06d}.bin"))
                    and os.path.exists(os.path.join(seq, "voxels", f"{fr:06d}.invalid"))):
                out.append((seq, fr))
    return out


class FrameCache:
    """Keeps raw inputs (uint8 image, points, gt) of each frame in memory; `get`
    returns the model inputs exactly as sphere_ref.kitti.load_frame builds them
    (config frames [0] only: one image)."""

    def __init__(self, cfg, lut):
        self.cfg = cfg
        self.lut = lut
        self.mem = {}
        self.calib = {}
        self.poses = {}

    def get(self, seq: str, fr: int):
        cfg = self.cfg
        key = (seq, fr)
        if key not in self.mem:
            img = read_image(os.path.join(seq, "image_2", f"{fr:06d}.png"))[:cfg.image_height, :cfg.image_width].clone()
            pts = read_points(os.path.join(seq, "velodyne", f"{fr:06d}.bin"))
            gt = torch.from_numpy(load_gt(seq, fr, self.lut))
            self.mem[key] = (img, pts, gt)
        img, pts, gt = self.mem[key]
        if seq not in self.calib:
            self.calib[seq] = geometry.read_calib(os.path.join(seq, "calib.txt"))
            self.poses[seq] = geometry.read_poses(os.path.join(seq, "poses.txt"))
        mats = geometry.projection_matrices(cfg, self.calib[seq], self.poses[seq], fr)
        images = [normalize_image(img, cfg.image_height, cfg.image_width)]
        return images, mats, pts, gt
