"""Re-derive later stages of the committed fixture from its earlier stages and the
weights with plain numpy (float64), following SPEC and tools/README.md literally and
independently of sphere_ref.model. This checks that the stored tensors mean what the
fixture README says."""
import json
import math
import os

import numpy as np
import pytest

from sphere_ref import st
from sphere_ref.config import REPO_ROOT, ORIGIN

FIX = os.path.join(REPO_ROOT, "tests", "fixtures", "tiny")
pytestmark = pytest.mark.skipif(not os.path.exists(os.path.join(FIX, "stages.safetensors")),
                                reason="fixtures not generated")


@pytest.fixture(scope="module")
def fx():
    s, meta = st.load(os.path.join(FIX, "stages.safetensors"))
    sd, _ = st.load(os.path.join(FIX, "weights.safetensors"))
    d, _ = st.load(os.path.join(FIX, "stages_dot.safetensors"))
    cfg = json.loads(meta["sphere.config"])
    np64 = lambda t: {k: v.numpy().astype(np.float64) for k, v in t.items()}  # noqa: E731
    return np64(s), np64(sd), np64(d), cfg


def close(a, b, name):
    tol = 1e-4 + 1e-3 * np.abs(b).max()
    err = np.abs(a - b).max()
    assert err <= tol, f"{name}: max err {err} > {tol}"


def test_tpv_and_similarity_and_anchors(fx):
    s, w, d, cfg = fx
    X, Y, Z = cfg["feature_grid"]
    f_tpv = (s["w"][0][None] * s["F_XY"][:, :, :, None] + s["w"][1][None] * s["F_YZ"][:, None, :, :]
             + s["w"][2][None] * s["F_ZX"][:, :, None, :])
    close(f_tpv, s["F_tpv"], "F_tpv")
    a = s["F_voxel"].reshape(16, -1)
    b = s["F_tpv"].reshape(16, -1)
    dot = (a * b).sum(0)
    cos = dot / np.maximum(np.sqrt((a * a).sum(0)) * np.sqrt((b * b).sum(0)), 1e-8)
    close(cos.reshape(X, Y, Z), s["M_sim"], "M_sim cosine")
    close(dot.reshape(X, Y, Z), d["M_sim"], "M_sim dot")
    K = cfg["anchors"]
    for m, ref in ((s["M_sim"], s["P_anc"]), (d["M_sim"], d["P_anc"])):
        flat = m.reshape(-1)
        order = sorted(range(flat.size), key=lambda i: (-flat[i], i))[:K]
        assert order == ref.astype(np.int64).tolist()
    # pools
    close(s["F_3D"].max(axis=3), s["Pool_XY"], "Pool_XY")
    close(s["F_3D"].max(axis=1), s["Pool_YZ"], "Pool_YZ")
    close(s["F_3D"].max(axis=2), s["Pool_ZX"], "Pool_ZX")


def test_gaussian_properties(fx):
    s, w, d, cfg = fx
    X, Y, Z = cfg["feature_grid"]
    for st_ in (s, d):
        f_fused = s["F_voxel"] + s["F_tpv"]
        idx = st_["P_anc"].astype(np.int64)
        f_anc = f_fused.reshape(16, -1)[:, idx].T
        close(f_anc, st_["F_anc"], "F_anc")
        h = np.maximum(f_anc @ w["gs.fc1.weight"].T + w["gs.fc1.bias"], 0)
        g = h @ w["gs.fc2.weight"].T + w["gs.fc2.bias"]
        close(g, st_["G_raw"], "G_raw")
        cen = np.stack([idx // (Y * Z), (idx // Z) % Y, idx % Z], 1) + 0.5
        close(cen + np.tanh(g[:, 0:3]), st_["G_mean"], "G_mean")
        close(cfg["scale_max"] / (1 + np.exp(-g[:, 3:6])), st_["G_scale"], "G_scale")
        r = g[:, 6:10]
        close(r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12), st_["G_rot"], "G_rot")
        close(1 / (1 + np.exp(-g[:, 10])), st_["G_opacity"], "G_opacity")
        close(f_anc @ w["ssh.expand.weight"].T + w["ssh.expand.bias"], st_["F_exp"], "F_exp")


def test_splatting_at_sampled_voxels(fx):
    s, w, _, cfg = fx
    u = cfg["upsample"]
    N = cfg["classes"]
    J = (cfg["sh_degree"] + 1) ** 2
    rng = np.random.default_rng(0)
    Xo, Yo, Zo = cfg["output_grid"]
    nz = np.argwhere(np.abs(s["V_gauss"]).sum(0) > 0)
    picks = np.concatenate([nz[rng.choice(len(nz), 150, replace=False)],
                            rng.integers(0, [Xo, Yo, Zo], size=(50, 3))])
    C0, C1 = 0.28209479177387814, 0.4886025119029199
    for a, b, c in picks:
        x = np.array([a + 0.5, b + 0.5, c + 0.5]) / u
        acc = np.zeros(N)
        for i in range(cfg["anchors"]):
            m, sc = s["G_mean"][i], s["G_scale"][i]
            dv = x - m
            if np.abs(dv).max() > 3 * sc.max():
                continue
            qw, qx, qy, qz = s["G_rot"][i]
            R = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                          [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                          [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
            q = (((R.T @ dv) / sc) ** 2).sum()
            dr = dv / max(np.linalg.norm(dv), 1e-6)
            Yb = np.array([C0, -C1 * dr[1], C1 * dr[2], -C1 * dr[0]])[:J]
            acc += s["G_opacity"][i] * math.exp(-q / 2) * (s["F_exp"][i].reshape(N, J) @ Yb)
        err = np.abs(acc - s["V_gauss"][:, a, b, c]).max()
        assert err <= 1e-4 + 1e-3 * np.abs(s["V_gauss"]).max(), (a, b, c, err)


def test_voxel_head_and_labels(fx):
    s, w, _, cfg = fx
    u = cfg["upsample"]
    f = s["F_voxel"] + s["F_tpv"]
    # separable trilinear, align_corners=False
    for axis in (1, 2, 3):
        n = f.shape[axis]
        o = np.arange(n * u)
        src = np.maximum((o + 0.5) / u - 0.5, 0)
        i0 = np.floor(src).astype(np.int64)
        i1 = np.minimum(i0 + 1, n - 1)
        lam = (src - i0).reshape([-1 if k == axis else 1 for k in range(4)])
        f = np.take(f, i0, axis=axis) * (1 - lam) + np.take(f, i1, axis=axis) * lam
    h = np.moveaxis(f, 0, -1)
    mu = h.mean(-1, keepdims=True)
    var = ((h - mu) ** 2).mean(-1, keepdims=True)
    h = (h - mu) / np.sqrt(var + 1e-5) * w["head.norm.weight"] + w["head.norm.bias"]
    v = np.moveaxis(h @ w["head.linear.weight"].T + w["head.linear.bias"], -1, 0)
    close(v, s["V_voxel"], "V_voxel")
    labels = np.argmax(s["V_voxel"].astype(np.float32) + s["V_gauss"].astype(np.float32), axis=0)
    assert (labels == s["labels"]).all()


def test_fov_mask_from_calibration(fx):
    s, _, _, cfg = fx
    from sphere_ref import geometry
    calib = geometry.read_calib(os.path.join(FIX, "sequence", "calib.txt"))
    X, Y, Z = cfg["feature_grid"]
    fvs = 51.2 / X
    M = calib["P2"] @ calib["Tr"]
    ii, jj, kk = np.meshgrid(np.arange(X), np.arange(Y), np.arange(Z), indexing="ij")
    p = np.stack([ii, jj, kk], -1).reshape(-1, 3) + 0.5
    p = np.array(ORIGIN) + p * fvs
    q = p @ M[:, :3].T + M[:, 3]
    uu, vv = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    valid = (q[:, 2] > 0.1) & (uu >= 0) & (uu < cfg["image_width"]) & (vv >= 0) & (vv < cfg["image_height"])
    assert (valid.reshape(X, Y, Z) == s["fov_mask"].astype(bool)).all()
    assert 0.5 < valid.mean() < 0.8


def bilinear(f, fx, fy):
    C, Hf, Wf = f.shape
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    out = np.zeros((C, fx.size))
    for dy in (0, 1):
        for dx in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            wgt = (1 - np.abs(fx - xi)) * (1 - np.abs(fy - yi))
            ok = (xi >= 0) & (xi < Wf) & (yi >= 0) & (yi < Hf)
            out += np.where(ok, f[:, np.clip(yi, 0, Hf - 1), np.clip(xi, 0, Wf - 1)] * wgt, 0)
    return out


def test_lift_from_stored_image_features(fx):
    s, _, _, cfg = fx
    from sphere_ref import geometry
    seq = os.path.join(FIX, "sequence")
    calib = geometry.read_calib(os.path.join(seq, "calib.txt"))
    poses = geometry.read_poses(os.path.join(seq, "poses.txt"))
    X, Y, Z = cfg["feature_grid"]
    fvs = 51.2 / X
    ii, jj, kk = np.meshgrid(np.arange(X), np.arange(Y), np.arange(Z), indexing="ij")
    p = np.array(ORIGIN) + (np.stack([ii, jj, kk], -1).reshape(-1, 3) + 0.5) * fvs
    acc = np.zeros((16, p.shape[0]))
    cnt = np.zeros(p.shape[0])
    cur = 1
    for off in cfg["frames"]:
        T = calib["Tr"] if off == 0 else np.linalg.inv(poses[cur + off]) @ poses[cur] @ calib["Tr"]
        M = calib["P2"] @ T
        q = p @ M[:, :3].T + M[:, 3]
        uu, vv = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        valid = (q[:, 2] > 0.1) & (uu >= 0) & (uu < cfg["image_width"]) & (vv >= 0) & (vv < cfg["image_height"])
        smp = bilinear(s[f"F_img.{off}"], (uu + 0.5) / 16 - 0.5, (vv + 0.5) / 16 - 0.5)
        acc += np.where(valid, smp, 0)
        cnt += valid
    lift = np.where(cnt > 0, acc / np.maximum(cnt, 1), 0).reshape(16, X, Y, Z)
    close(lift, s["F_lift"], "F_lift")
    assert (cnt.reshape(X, Y, Z) == s["lift_count"]).all()


def test_occupancy_and_fuse(fx):
    s, w, _, cfg = fx
    X, Y, Z = cfg["feature_grid"]
    pts = np.fromfile(os.path.join(FIX, "sequence", "velodyne", "000001.bin"), dtype=np.float32).reshape(-1, 4)
    c = np.floor((pts[:, :3].astype(np.float64) - np.array(ORIGIN)) / (51.2 / X)).astype(np.int64)
    ok = ((c >= 0) & (c < np.array([X, Y, Z]))).all(1)
    occ = np.zeros((X, Y, Z))
    occ[c[ok, 0], c[ok, 1], c[ok, 2]] = 1
    assert (occ == s["O"][0]).all()
    x = np.concatenate([s["F_lift"], s["F_depth"]], 0)
    wf = w["lift.fuse.weight"].reshape(16, 24)
    f3d = np.einsum("oc,cxyz->oxyz", wf, x) + w["lift.fuse.bias"][:, None, None, None]
    close(f3d, s["F_3D"], "F_3D")
