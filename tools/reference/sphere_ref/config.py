"""Model configurations (SPEC section 2), read from assets/configs/*.json."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import List

# Fixed by SPEC section 1.
SCENE_SIZE = (51.2, 51.2, 6.4)
ORIGIN = (0.0, -25.6, -2.0)

REPO_ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
CONFIG_DIR = os.path.join(REPO_ROOT, "assets", "configs")

FIELDS = [
    "name", "image_height", "image_width", "backbone_blocks", "backbone_width",
    "channels", "feature_grid", "output_grid", "upsample", "anchors", "sh_degree",
    "classes", "frames", "depth_branch", "similarity", "scale_max",
]


@dataclass
class Config:
    name: str
    image_height: int
    image_width: int
    backbone_blocks: List[int]
    backbone_width: int
    channels: int
    feature_grid: List[int]
    output_grid: List[int]
    upsample: int
    anchors: int
    sh_degree: int
    classes: int
    frames: List[int]
    depth_branch: bool = True
    similarity: str = "cosine"
    scale_max: float = 1.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        X, Y, Z = self.feature_grid
        u = self.upsample
        assert list(self.output_grid) == [X * u, Y * u, Z * u], "output_grid != feature_grid * upsample"
        assert X % 4 == 0 and Y % 4 == 0 and Z % 4 == 0, "feature grid must be divisible by 4"
        assert self.similarity in ("cosine", "dot")
        assert 0 <= self.sh_degree <= 3
        assert self.frames[0] == 0, "frames[0] must be the current frame (offset 0)"
        # Voxels are cubes (SPEC section 2).
        fv = [s / n for s, n in zip(SCENE_SIZE, self.feature_grid)]
        assert max(fv) - min(fv) < 1e-9, f"feature voxels are not cubes: {fv}"

    @property
    def output_voxel_size(self) -> float:
        return SCENE_SIZE[0] / self.output_grid[0]

    @property
    def feature_voxel_size(self) -> float:
        return self.output_voxel_size * self.upsample

    @property
    def sh_coeffs(self) -> int:
        return (self.sh_degree + 1) ** 2

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in FIELDS}
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        """Compact JSON string stored as safetensors metadata "sphere.config"."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    def replace(self, **kw) -> "Config":
        d = self.to_dict()
        d.update(kw)
        return config_from_dict(d)


def config_from_dict(d: dict) -> Config:
    known = {k: d[k] for k in FIELDS if k in d}
    extra = {k: v for k, v in d.items() if k not in FIELDS}
    return Config(**known, extra=extra)


def load_config(name_or_path: str) -> Config:
    path = name_or_path
    if not os.path.exists(path):
        path = os.path.join(CONFIG_DIR, f"{name_or_path}.json")
    with open(path) as f:
        return config_from_dict(json.load(f))
