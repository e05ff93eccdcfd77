"""Reading a frame from a KITTI-format sequence folder, as the engine does.

sequence/
  image_2/NNNNNN.png   8-bit RGB, at least H x W of the config (cropped top-left)
  calib.txt            P0..P3 and Tr (12 floats each)
  poses.txt            one 3x4 cam0 -> world pose per frame (needed for past frames)
  velodyne/NNNNNN.bin  optional float32 x, y, z, r points in the current LiDAR frame
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np
import torch
from PIL import Image

from .config import Config
from . import geometry
from .model import normalize_image


def read_image(path: str) -> torch.Tensor:
    with Image.open(path) as im:
        arr = np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    return torch.from_numpy(arr)


def read_points(path: str) -> torch.Tensor:
    return torch.from_numpy(np.fromfile(path, dtype=np.float32).reshape(-1, 4).copy())


def load_frame(cfg: Config, seq: str, cur: int, use_points: bool = True):
    calib = geometry.read_calib(os.path.join(seq, "calib.txt"))
    pp = os.path.join(seq, "poses.txt")
    poses = geometry.read_poses(pp) if os.path.exists(pp) else None
    mats = geometry.projection_matrices(cfg, calib, poses, cur)
    images = []
    for off, M in zip(cfg.frames, mats):
        path = os.path.join(seq, "image_2", f"{cur + off:06d}.png")
        if M is None or not os.path.exists(path):
            images.append(None)
            continue
        images.append(normalize_image(read_image(path), cfg.image_height, cfg.image_width))
    mats = [m if im is not None else None for m, im in zip(mats, images)]
    points: Optional[torch.Tensor] = None
    vp = os.path.join(seq, "velodyne", f"{cur:06d}.bin")
    if use_points and os.path.exists(vp):
        points = read_points(vp)
    return images, mats, points
