"""SemanticKITTI constants and file writers.

CALIB_00 is the published KITTI odometry calibration of sequence 00 (P0..P3 rectified
projections, Tr velodyne -> cam0), byte for byte as in
../shared/data/semantickitti/sequences/00/calib.txt.  COLORS_BGR and LEARNING_MAP are the
entries of semantic-kitti.yaml (PRBonn/semantic-kitti-api, MIT) for the raw ids this
generator uses; tests/test_synth.py checks both against the shared files.
"""
from __future__ import annotations

import os

import numpy as np

GRID = (256, 256, 32)
VOXEL = 0.2
# current SemanticKITTI release (after semantic-kitti-api issue #49): origin z = -2.0
ORIGIN = np.array([0.0, -25.6, -2.0])

CALIB_00 = """\
P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03
P3: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03
Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01
"""

# image size that goes with sequence 00's calibration (sequences 00-02: 1241 x 376)
IMAGE_W, IMAGE_H = 1241, 376

# raw id -> [b, g, r] (semantic-kitti.yaml color_map)
COLORS_BGR = {
    10: [245, 150, 100], 11: [245, 230, 100], 15: [150, 60, 30], 18: [180, 30, 80],
    20: [255, 0, 0], 30: [30, 30, 255], 31: [200, 40, 255], 32: [90, 30, 150], 40: [255, 0, 255],
    44: [255, 150, 255], 48: [75, 0, 75], 49: [75, 0, 175], 50: [0, 200, 255],
    51: [50, 120, 255], 60: [170, 255, 150], 70: [0, 175, 0], 71: [0, 60, 135],
    72: [80, 240, 150], 80: [150, 240, 255], 81: [0, 0, 255], 252: [245, 150, 100],
}
# raw id -> class (semantic-kitti.yaml learning_map), for the ids used here
LEARNING_MAP = {
    10: 1, 11: 2, 15: 3, 18: 4, 20: 5, 30: 6, 31: 7, 32: 8, 40: 9, 44: 10, 48: 11, 49: 12,
    50: 13, 51: 14, 60: 9, 70: 15, 71: 16, 72: 17, 80: 18, 81: 19, 252: 1,
}
CLASS_NAMES = ["empty", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person",
               "bicyclist", "motorcyclist", "road", "parking", "sidewalk", "other-ground",
               "building", "fence", "vegetation", "trunk", "terrain", "pole", "traffic-sign"]


def parse_calib(text):
    out = {}
    for line in text.strip().splitlines():
        k, v = line.split(":", 1)
        out[k.strip()] = np.array([float(x) for x in v.split()], dtype=np.float64).reshape(3, 4)
    return out


def calib_text(scale=1.0):
    """calib.txt content; scale != 1 scales rows 0-1 of P0..P3 (tiny mode only)."""
    if scale == 1.0:
        return CALIB_00
    lines = []
    for line in CALIB_00.strip().splitlines():
        k, v = line.split(":", 1)
        m = np.array([float(x) for x in v.split()]).reshape(3, 4)
        if k.startswith("P"):
            m[:2] *= scale
        lines.append(k + ": " + " ".join(f"{x:.12e}" for x in m.reshape(-1)))
    return "\n".join(lines) + "\n"


def read_yaml_maps(path):
    """Minimal reader of semantic-kitti.yaml: {section: {int: value}} for the flat maps."""
    out, cur = {}, None
    with open(path) as f:
        for raw in f:
            line = raw.split("#", 1)[0].rstrip()
            if not line.strip():
                continue
            if not line.startswith(" ") and line.endswith(":"):
                cur = line[:-1].strip()
                out[cur] = {}
                continue
            if cur is None or ":" not in line:
                continue
            k, v = line.split(":", 1)
            k, v = k.strip(), v.strip()
            try:
                key = int(k)
            except ValueError:
                continue
            if v.startswith("["):
                val = [int(x) for x in v.strip("[]").split(",")]
            elif v in ("True", "False"):
                val = v == "True"
            else:
                try:
                    val = int(v)
                except ValueError:
                    try:
                        val = float(v)
                    except ValueError:
                        val = v.strip('"')
            out[cur][key] = val
    return out


def pack_bits(mask):
    """bool [256,256,32] -> 262,144 bytes, MSB first (semantic-kitti-api pack)."""
    return np.packbits(np.asarray(mask, dtype=bool).reshape(-1)).tobytes()


def unpack_bits(data):
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8)).reshape(GRID).astype(bool)


def write_bytes(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def voxel_centres_velo():
    """(256,256,32,3) float64 voxel centres in the velodyne frame."""
    ix = (np.arange(GRID[0]) + 0.5) * VOXEL + ORIGIN[0]
    iy = (np.arange(GRID[1]) + 0.5) * VOXEL + ORIGIN[1]
    iz = (np.arange(GRID[2]) + 0.5) * VOXEL + ORIGIN[2]
    X, Y, Z = np.meshgrid(ix, iy, iz, indexing="ij")
    return np.stack([X, Y, Z], axis=-1)


def voxelize(points_velo):
    """(n,3) velodyne points -> bool grid of the voxels they fall in."""
    idx = np.floor((points_velo - ORIGIN) / VOXEL).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(GRID)), axis=1)
    idx = idx[ok]
    g = np.zeros(GRID, dtype=bool)
    g[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return g
