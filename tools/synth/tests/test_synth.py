"""pytest tools/synth/tests -- formats, classes, visibility, determinism, geometry."""
import hashlib
import os
import sys

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from synth import cli, kitti  # noqa: E402

DATA = os.environ.get("SPHERE_DATA", os.path.join(os.path.dirname(__file__), "..", "..", "..", "..", "shared", "data"))
YAML = os.path.join(DATA, "semantickitti", "semantic-kitti.yaml")
CALIB = os.path.join(DATA, "semantickitti", "sequences", "00", "calib.txt")
N = 2_097_152


def gen(root, **kw):
    args = dict(sequence="03", frames=2, seed=5, size="tiny")
    args.update(kw)
    return cli.generate(str(root), log=lambda s: None, **args)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_tiny")
    stats = gen(root)
    return root, os.path.join(str(root), "sequences", "03"), stats


def read_frame(seq, i):
    v = os.path.join(seq, "voxels", f"{i:06d}")
    L = np.fromfile(v + ".label", dtype="<u2").reshape(kitti.GRID)
    bits = {e: kitti.unpack_bits(open(v + "." + e, "rb").read()) for e in ("bin", "invalid", "occluded")}
    return L, bits


def tree_hashes(root):
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


@pytest.mark.skipif(not os.path.exists(YAML), reason="shared data not found")
def test_constants_match_shared_files():
    assert kitti.CALIB_00 == open(CALIB).read()
    y = kitti.read_yaml_maps(YAML)
    for raw, bgr in kitti.COLORS_BGR.items():
        assert y["color_map"][raw] == bgr, raw
    for raw, cls in kitti.LEARNING_MAP.items():
        assert y["learning_map"][raw] == cls, raw
        assert cls != 0, f"raw id {raw} maps to class 0"


@pytest.mark.skipif(not os.path.exists(YAML), reason="shared data not found")
def test_used_ids_map_to_nonzero_classes(tiny):
    y = kitti.read_yaml_maps(YAML)["learning_map"]
    _, seq, _ = tiny
    for i in range(2):
        L, _ = read_frame(seq, i)
        for raw in np.unique(L).tolist():
            if raw:
                assert y[raw] != 0, raw


def test_layout_and_sizes(tiny):
    _, seq, _ = tiny
    W, H = 310, 94
    cal = kitti.parse_calib(open(os.path.join(seq, "calib.txt")).read())
    assert sorted(cal) == ["P0", "P1", "P2", "P3", "Tr"]
    poses = np.loadtxt(os.path.join(seq, "poses.txt"))
    assert poses.shape == (2, 12)
    assert len(open(os.path.join(seq, "times.txt")).read().split()) == 2
    for i in range(2):
        n = f"{i:06d}"
        for cam in ("image_2", "image_3"):
            with Image.open(os.path.join(seq, cam, n + ".png")) as im:
                assert im.size == (W, H) and im.mode == "RGB"
        with Image.open(os.path.join(seq, "depth", n + ".png")) as im:
            assert im.size == (W, H) and im.mode in ("I;16", "I")
        v = os.path.join(seq, "voxels", n)
        assert os.path.getsize(v + ".label") == 2 * N
        for e in ("bin", "invalid", "occluded"):
            assert os.path.getsize(v + "." + e) == N // 8
        sz = os.path.getsize(os.path.join(seq, "velodyne", n + ".bin"))
        assert sz > 0 and sz % 16 == 0


def test_full_size_frame(tmp_path):
    st = gen(tmp_path, frames=1, size="full", seed=1, sequence="00")  # invalid 28 %
    seq = os.path.join(str(tmp_path), "sequences", "00")
    assert open(os.path.join(seq, "calib.txt")).read() == kitti.CALIB_00
    with Image.open(os.path.join(seq, "image_2", "000000.png")) as im:
        assert im.size == (kitti.IMAGE_W, kitti.IMAGE_H)
        img = np.asarray(im)
    assert img.std() > 20
    assert len(np.unique(img.reshape(-1, 3) // 32, axis=0)) >= 10
    assert st[0]["classes"] >= 12
    assert 0.15 <= st[0]["invalid"] <= 0.40


def test_classes_and_labels(tiny):
    _, seq, stats = tiny
    for i in range(2):
        L, _ = read_frame(seq, i)
        ids = set(np.unique(L).tolist()) - {0}
        assert ids <= set(kitti.LEARNING_MAP)
        classes = {kitti.LEARNING_MAP[r] for r in ids}
        assert len(classes) >= 12, classes
        assert stats[i]["classes"] == len(classes)
        occ = (L > 0).mean()
        assert 0.03 < occ < 0.30


def test_visibility_masks(tiny):
    _, seq, _ = tiny
    for i in range(2):
        L, b = read_frame(seq, i)
        inv, occl, scan = b["invalid"], b["occluded"], b["bin"]
        assert 0.15 <= inv.mean() <= 0.40, inv.mean()      # real files: 19-29 %
        assert 0.30 <= occl.mean() <= 0.80, occl.mean()    # real files: 50-68 %
        assert not (inv & ~occl).any()                     # as in the real files
        assert not (scan & inv).any()
        assert not (scan & ~occl).any()
        assert scan.sum() > 1000
        # free space right in front of the sensor, above the road, is valid and unoccluded
        assert not inv[5:40, 120:136, 12:20].any()
        assert occl[5:40, 120:136, 12:20].mean() < 0.05


def test_scan_matches_labels_without_noise(tmp_path):
    gen(tmp_path, frames=1, lidar_noise=0.0, seed=2)
    L, b = read_frame(os.path.join(str(tmp_path), "sequences", "03"), 0)
    lab = np.array([kitti.LEARNING_MAP.get(r, 0) for r in range(260)])[L]
    assert (lab[b["bin"]] > 0).mean() > 0.9


def test_determinism(tiny, tmp_path):
    root, _, _ = tiny
    gen(tmp_path)
    assert tree_hashes(str(root)) == tree_hashes(str(tmp_path))
    other = tmp_path / "other"
    gen(other, seed=6)
    a = tree_hashes(str(root))
    b = tree_hashes(str(other))
    assert a["sequences/03/voxels/000000.label"] != b["sequences/03/voxels/000000.label"]


def test_poses(tiny):
    _, seq, _ = tiny
    P = np.loadtxt(os.path.join(seq, "poses.txt")).reshape(-1, 3, 4)
    assert np.allclose(P[0], np.eye(4)[:3], atol=1e-8)
    step = np.linalg.norm(P[1][:, 3] - P[0][:, 3])
    assert 0.5 <= step <= 1.0
    R = P[1][:, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-7)


def test_points_project_onto_rendered_surfaces(tiny):
    _, seq, _ = tiny
    cal = kitti.parse_calib(open(os.path.join(seq, "calib.txt")).read())
    Tr = np.vstack([cal["Tr"], [0, 0, 0, 1]])
    for i in range(2):
        n = f"{i:06d}"
        pts = np.fromfile(os.path.join(seq, "velodyne", n + ".bin"), dtype=np.float32).reshape(-1, 4)
        assert np.isfinite(pts).all() and (pts[:, 3] >= 0).all() and (pts[:, 3] <= 1).all()
        X = np.c_[pts[:, :3].astype(np.float64), np.ones(len(pts))]
        uvw = X @ (cal["P2"] @ Tr).T
        assert (uvw[:, 2] > 0).all()
        u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
        v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
        with Image.open(os.path.join(seq, "depth", n + ".png")) as im:
            depth = np.asarray(im, dtype=np.float64) / 256.0
        with Image.open(os.path.join(seq, "image_2", n + ".png")) as im:
            img = np.asarray(im).astype(np.int64)
        H, W = depth.shape
        inb = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        assert inb.mean() > 0.97
        u, v, z = u[inb], v[inb], uvw[inb, 2]
        assert (depth[v, u] > 0).mean() > 0.97            # lands on rendered geometry, not sky
        good = depth[v, u] > 0
        assert np.median(np.abs(depth[v, u][good] - z[good]) / z[good]) < 0.05
        # sky pixels (no depth) have the sky colour: blue channel brightest, never class colours
        sky = depth == 0
        assert sky.any()
        s = img[sky]
        assert (s[:, 2] >= s[:, 0]).mean() > 0.99
        # and the pixels the points hit are not sky-coloured on average
        hit_cols = img[v, u]
        assert np.abs(hit_cols.mean(axis=0) - s.mean(axis=0)).max() > 30
