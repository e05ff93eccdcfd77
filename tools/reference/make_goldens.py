#!/usr/bin/env python3
"""Write the golden fixtures of the `tiny` config to tests/fixtures/tiny/.

    .venv-ref/bin/python tools/reference/make_goldens.py [--out DIR] [--check]

Everything is deterministic (fixed seeds, one thread, deterministic algorithms, our own
byte-stable safetensors writer); running it twice gives the same bytes (--check
regenerates into a temporary folder and compares sha256 with the committed files).

Inputs (a 2-frame KITTI-format sequence, sequence/):
  * frame 000000 = real SemanticKITTI 00 frame 000000, frame 000001 = real frame 000005
    (image, pose); the current frame is 000001, the tiny config's offset -1 is 000000.
  * images: the real 1241x376 PNGs resized (PIL bilinear) to 215x65 so that the config's
    64x192 top-left crop keeps the KITTI field of view's vertical extent; calib.txt holds
    the real P0..P3 scaled to that resize (with the half-pixel correction
    u' = sx (u + 0.5) - 0.5) and the real Tr.
  * poses.txt: the real poses of frames 0 and 5 (text lines copied verbatim).
  * velodyne/000001.bin: every 24th point of the real scan 000000, moved into frame 5's
    LiDAR frame with the real poses, dropping points within 1e-3 voxel of a voxel face
    (so voxelisation cannot depend on rounding).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile

import numpy as np
import torch
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from sphere_ref import geometry, kitti, st  # noqa: E402
from sphere_ref.config import REPO_ROOT, load_config  # noqa: E402
from sphere_ref.init import build  # noqa: E402
from sphere_ref.splat import splat_gaussians  # noqa: E402

DATA = os.environ.get("SPHERE_DATA", os.path.join(REPO_ROOT, "..", "shared", "data"))
SEQ00 = os.path.join(DATA, "semantickitti", "sequences", "00")
REAL_FRAMES = (0, 5)  # fixture frames 000000, 000001
POINT_STRIDE = 24
FIRST_SEED = 1
# Seed selection: the first seed from FIRST_SEED whose K-th and (K+1)-th similarity scores
# differ by more than GAP_REL (relative; SPEC section 9 asks for 1e-3, we keep 2x headroom)
# and whose consecutive top-(K+1) scores all differ by more than ADJ_REL (so the anchor
# ORDER is well defined too), in both similarity modes.
GAP_REL = 2e-3
ADJ_REL = 1e-4

# What the stage files hold (names -> dtype conversions); see tests/fixtures/tiny/README.md
INT_STAGES = {"P_anc": torch.int32, "labels": torch.uint8, "fov_mask": torch.uint8,
              "lift_count": torch.uint8}
COSINE_STAGES = [
    "F_img.0", "F_img.-1", "F_lift", "fov_mask", "lift_count", "O", "F_depth", "F_3D",
    "B", "D1", "D2", "F_voxel", "Pool_XY", "Pool_YZ", "Pool_ZX", "F_XY", "F_YZ", "F_ZX",
    "w", "F_tpv", "M_sim", "P_anc", "F_anc", "G_raw", "G_mean", "G_scale",
    "G_rot", "G_opacity", "F_exp", "V_gauss", "V_voxel", "labels",
]
DOT_STAGES = ["M_sim", "P_anc", "F_anc", "G_raw", "G_mean", "G_scale", "G_rot",
              "G_opacity", "F_exp", "labels"]


def setup_determinism():
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    torch.backends.mkldnn.enabled = False  # plain ATen kernels: no ISA-dependent paths


def scale_projection(P: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Projection for an image resized by (sx, sy): u' = sx (u + 0.5) - 0.5."""
    Q = P.copy()
    Q[0] = sx * P[0] + (0.5 * sx - 0.5) * P[2]
    Q[1] = sy * P[1] + (0.5 * sy - 0.5) * P[2]
    return Q


def write_sequence(cfg, seq: str) -> dict:
    os.makedirs(os.path.join(seq, "image_2"), exist_ok=True)
    os.makedirs(os.path.join(seq, "velodyne"), exist_ok=True)
    info = {}
    # images
    s = cfg.image_height / 370.0  # the full configs crop 370 rows of the 376-row images
    sizes = set()
    for fi, rf in enumerate(REAL_FRAMES):
        with Image.open(os.path.join(SEQ00, "image_2", f"{rf:06d}.png")) as im:
            im = im.convert("RGB")
            W0, H0 = im.size
            nw, nh = round(W0 * s), round(H0 * s)
            sizes.add((W0, H0, nw, nh))
            small = im.resize((nw, nh), Image.BILINEAR)
            small.save(os.path.join(seq, "image_2", f"{fi:06d}.png"), optimize=False,
                       compress_level=9)
    assert len(sizes) == 1
    W0, H0, nw, nh = sizes.pop()
    assert nw >= cfg.image_width and nh >= cfg.image_height
    sx, sy = nw / W0, nh / H0
    info["image_size"] = [nw, nh]
    # calib
    calib = geometry.read_calib(os.path.join(SEQ00, "calib.txt"))
    with open(os.path.join(seq, "calib.txt"), "w") as f:
        for k in ("P0", "P1", "P2", "P3"):
            Q = scale_projection(calib[k], sx, sy)
            f.write(f"{k}: " + " ".join(f"{x:.12e}" for x in Q.reshape(-1)) + "\n")
        f.write("Tr: " + " ".join(f"{x:.12e}" for x in calib["Tr"][:3].reshape(-1)) + "\n")
    # poses (verbatim lines)
    with open(os.path.join(SEQ00, "poses.txt")) as f:
        lines = f.read().splitlines()
    with open(os.path.join(seq, "poses.txt"), "w") as f:
        for rf in REAL_FRAMES:
            f.write(lines[rf] + "\n")
    # points: real scan 0 moved into frame 5's LiDAR frame
    poses = geometry.read_poses(os.path.join(SEQ00, "poses.txt"))
    Tr = calib["Tr"]
    A = np.linalg.inv(Tr) @ np.linalg.inv(poses[REAL_FRAMES[1]]) @ poses[REAL_FRAMES[0]] @ Tr
    raw = np.fromfile(os.path.join(SEQ00, "velodyne", f"{REAL_FRAMES[0]:06d}.bin"),
                      dtype=np.float32).reshape(-1, 4)[::POINT_STRIDE]
    xyz = raw[:, :3].astype(np.float64) @ A[:3, :3].T + A[:3, 3]
    pts = np.concatenate([xyz, raw[:, 3:4]], 1).astype(np.float32)
    c = geometry.point_voxel_coords(cfg, torch.from_numpy(pts)).double().numpy()
    frac = np.abs(c - np.round(c))
    keep = (frac >= 1e-3).all(axis=1)
    pts = np.ascontiguousarray(pts[keep])
    pts.tofile(os.path.join(seq, "velodyne", "000001.bin"))
    info["points"] = int(pts.shape[0])
    return info


def run(cfg, model, seq):
    images, mats, points = kitti.load_frame(cfg, seq, 1)
    with torch.no_grad():
        return model(images, mats, points)


def score_gap(m_sim: torch.Tensor, k: int):
    s = torch.sort(m_sim.reshape(-1), descending=True, stable=True).values.double()
    gap = (s[k - 1] - s[k]).item() / max(abs(s[k - 1].item()), 1e-30)
    adj = ((s[:k] - s[1:k + 1]) / s[:k].abs().clamp(min=1e-30)).min().item()
    return gap, adj, s[k - 1].item(), s[k].item()


def label_margin(v: torch.Tensor) -> torch.Tensor:
    top2 = torch.topk(v, 2, dim=0).values
    return top2[0] - top2[1]


def make(out_dir: str, verbose: bool = True) -> dict:
    setup_determinism()
    cfg = load_config("tiny")
    seq = os.path.join(out_dir, "sequence")
    report = {"inputs": write_sequence(cfg, seq)}

    def fwd(m):
        return run(cfg, m, seq)

    seed = FIRST_SEED
    while True:
        model = build(cfg, seed, fwd)
        outs = fwd(model)
        gap_c, adj_c, _, _ = score_gap(outs["M_sim"], cfg.anchors)
        model.cfg = cfg.replace(similarity="dot")
        outs_dot = fwd(model)
        model.cfg = cfg
        gap_d, adj_d, _, _ = score_gap(outs_dot["M_sim"], cfg.anchors)
        ok = min(gap_c, gap_d) > GAP_REL and min(adj_c, adj_d) > ADJ_REL
        if verbose:
            print(f"seed {seed}: K-th/(K+1)-th gap cosine {gap_c:.3e} dot {gap_d:.3e}"
                  f" (min adjacent in top-K+1: {adj_c:.2e}, {adj_d:.2e}) {'ok' if ok else ''}")
        if ok:
            break
        seed += 1
    report["seed"] = seed
    report["gap_cosine"], report["gap_dot"] = gap_c, gap_d
    report["adjacent_gap_cosine"], report["adjacent_gap_dot"] = adj_c, adj_d

    # stages left out of the files are exact f32 sums of stored ones
    for o in (outs, outs_dot):
        assert torch.equal(o["F_fused"], o["F_voxel"] + o["F_tpv"])
        assert torch.equal(o["V_SSC"], o["V_voxel"] + o["V_gauss"])

    # robustness diagnostics
    _, mats, _ = kitti.load_frame(cfg, seq, 1)
    report["lift_margins"] = geometry.lift_margins(cfg, mats)
    fov = outs["fov_mask"].float()
    report["fov_share"] = fov.mean().item()
    report["valid_any_share"] = (outs["lift_count"] > 0).float().mean().item()
    report["occupied_share"] = outs["O"].mean().item()
    for tag, o in (("cosine", outs), ("dot", outs_dot)):
        K = cfg.anchors
        _, margin = splat_gaussians(o["G_mean"], o["G_scale"], o["G_rot"], o["G_opacity"],
                                    o["F_exp"].view(K, cfg.classes, cfg.sh_coeffs),
                                    cfg.output_grid, cfg.upsample, cfg.sh_degree,
                                    return_margin=True)
        report[f"cube_margin_{tag}"] = margin
        lm = label_margin(o["V_SSC"])
        report[f"label_margin_lt_1e-5_{tag}"] = int((lm < 1e-5).sum())
        report[f"label_margin_lt_1e-4_{tag}"] = int((lm < 1e-4).sum())
        report[f"label_margin_lt_1e-3_{tag}"] = int((lm < 1e-3).sum())
        report[f"labels_changed_by_gauss_{tag}"] = float(
            (o["labels"] != torch.argmax(o["V_voxel"], 0)).float().mean())
        report[f"classes_present_{tag}"] = int(torch.unique(o["labels"]).numel())
        report[f"V_gauss_nonzero_{tag}"] = float((o["V_gauss"] != 0).any(0).float().mean())
    for k in ("F_img.0", "F_lift", "F_depth", "B", "F_voxel", "F_XY", "F_fused"):
        report[f"relu_active_{k}"] = float((outs[k] > 0).float().mean())

    # weights
    meta = {"sphere.config": cfg.to_json(), "sphere.format": "1"}
    sd = {k: v.detach().to(torch.float32).contiguous() for k, v in model.state_dict().items()}
    st.save(sd, os.path.join(out_dir, "weights.safetensors"), meta)
    report["parameters"] = int(sum(v.numel() for v in sd.values()))

    def stage_file(o, names, path, similarity):
        t = {}
        for n in names:
            v = o[n].detach()
            v = v.to(INT_STAGES[n]) if n in INT_STAGES else v.to(torch.float32)
            t[n] = v.contiguous()
        st.save(t, path, {"sphere.config": cfg.replace(similarity=similarity).to_json(),
                          "sphere.format": "1", "sphere.seed": str(seed),
                          "sphere.current_frame": "1"})

    stage_file(outs, COSINE_STAGES, os.path.join(out_dir, "stages.safetensors"), "cosine")
    stage_file(outs_dot, DOT_STAGES, os.path.join(out_dir, "stages_dot.safetensors"), "dot")
    with open(os.path.join(out_dir, "report.json"), "w") as f:
        json.dump(report, f, indent=1, sort_keys=True)
        f.write("\n")
    return report


def tree_hashes(root: str) -> dict:
    res = {}
    for dp, _, fns in os.walk(root):
        for fn in fns:
            p = os.path.join(dp, fn)
            rel = os.path.relpath(p, root)
            if rel == "README.md":
                continue
            with open(p, "rb") as f:
                res[rel] = (hashlib.sha256(f.read()).hexdigest(), os.path.getsize(p))
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(REPO_ROOT, "tests", "fixtures", "tiny"))
    ap.add_argument("--check", action="store_true",
                    help="regenerate into a temp dir and compare bytes with --out")
    args = ap.parse_args()
    if args.check:
        tmp = tempfile.mkdtemp()
        try:
            make(tmp, verbose=False)
            a, b = tree_hashes(args.out), tree_hashes(tmp)
            if a != b:
                for k in sorted(set(a) | set(b)):
                    if a.get(k) != b.get(k):
                        print("DIFFERS:", k, a.get(k), b.get(k))
                sys.exit(1)
            print(f"fixtures reproduced byte for byte ({len(a)} files)")
        finally:
            shutil.rmtree(tmp)
        return
    os.makedirs(args.out, exist_ok=True)
    for name in ("sequence",):
        shutil.rmtree(os.path.join(args.out, name), ignore_errors=True)
    rep = make(args.out)
    print(json.dumps(rep, indent=1, sort_keys=True))
    total = sum(s for _, s in tree_hashes(args.out).values())
    print(f"total bytes (without README.md): {total}")


if __name__ == "__main__":
    main()
