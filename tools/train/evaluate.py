"""Held-out evaluation with the PyTorch reference (full forward, eval mode), SPEC section 7.

    .venv-ref/bin/python tools/train/evaluate.py --weights assets/model/small.safetensors \
        --data out/synth_val --depth out/stereo_val [--sequences 00] [--anchors 64 256 1024] \
        [--similarity cosine dot] [--prior-data out/synth_train] [--json out/eval.json]

Frames are read by tools/train/datasets.py, as the trainer and the engine read them
(either layout, every temporal offset, the depth source of --depth).

Per frame: mask = gt != 255 (gt already has 255 on .invalid voxels and on raw ids whose
class is 0); an N x N int64 confusion matrix accumulated over all frames;
IoU_c = tp / (tp + fp + fn + 1e-15); mIoU over classes 1..N-1 (absent classes count,
with IoU 0, as the official evaluator does); SC IoU with classes 1..N-1 as "occupied",
precision and recall.
Variants: V_SSC (= V_voxel + V_gauss, the model's output) at each --anchors K (the first
K by the full forward; the others re-run the forward's top-K / MLP_GS / SH / splatting
lines on the same stage tensors, checked to reproduce the full forward's labels on the
first frame), and V_voxel alone (K-independent). Baselines: all-empty, and with --prior-data a
positional prior (each voxel gets its most frequent training class).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import datasets as D  # noqa: E402
from sphere_ref import st  # noqa: E402
from sphere_ref.config import config_from_dict  # noqa: E402
from sphere_ref.model import SPHERE, topk_desc, voxel_centres  # noqa: E402
from sphere_ref.splat import splat_gaussians  # noqa: E402
import torch.nn.functional as F  # noqa: E402

CLASSES = ["empty", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person",
           "bicyclist", "motorcyclist", "road", "parking", "sidewalk", "other-ground",
           "building", "fence", "vegetation", "trunk", "terrain", "pole", "traffic-sign"]


def confusion(pred: np.ndarray, gt: np.ndarray, n: int) -> np.ndarray:
    m = gt != 255
    return np.bincount(gt[m].astype(np.int64) * n + pred[m].astype(np.int64),
                       minlength=n * n).reshape(n, n)


def metrics(cm: np.ndarray) -> dict:
    n = cm.shape[0]
    tp = np.diag(cm).astype(np.float64)
    fp = cm.sum(0) - tp
    fn = cm.sum(1) - tp
    iou = tp / (tp + fp + fn + 1e-15)
    occ_tp = cm[1:, 1:].sum()
    occ_fp = cm[0, 1:].sum()
    occ_fn = cm[1:, 0].sum()
    return {
        "sc_iou": float(occ_tp / (occ_tp + occ_fp + occ_fn + 1e-15)),
        "sc_precision": float(occ_tp / (occ_tp + occ_fp + 1e-15)),
        "sc_recall": float(occ_tp / (occ_tp + occ_fn + 1e-15)),
        "miou": float(iou[1:].mean()),
        "iou": {CLASSES[c]: float(iou[c]) for c in range(1, n)},
        "present_gt": {CLASSES[c]: int(cm[c].sum()) for c in range(1, n)},
        "present_any": [CLASSES[c] for c in range(1, n) if cm[c].sum() + cm[:, c].sum() > 0],
    }


def labels_with_k(model, cfg, out):
    """Labels of V_voxel + V_gauss with cfg.anchors anchors: sphere_ref.model.SPHERE.forward's
    code from the top-K on, reusing the stage tensors of a forward pass `out`."""
    X, Y, Z = cfg.feature_grid
    C, N, K = cfg.channels, cfg.classes, cfg.anchors
    with torch.no_grad():
        p_anc = topk_desc(out["M_sim"].reshape(-1), K)
        f_anc = out["F_fused"].reshape(C, -1)[:, p_anc].t().contiguous()
        g = model.gs.fc2(F.relu(model.gs.fc1(f_anc)))
        mean = voxel_centres(p_anc, (X, Y, Z)) + torch.tanh(g[:, 0:3])
        scale = cfg.scale_max * torch.sigmoid(g[:, 3:6])
        r = g[:, 6:10]
        rot = r / torch.clamp(torch.sqrt((r * r).sum(dim=1, keepdim=True)), min=1e-12)
        opacity = torch.sigmoid(g[:, 10])
        f_exp = model.ssh.expand(f_anc)
        v_gauss = splat_gaussians(mean, scale, rot, opacity, f_exp.view(K, N, cfg.sh_coeffs),
                                  cfg.output_grid, cfg.upsample, cfg.sh_degree)
        return torch.argmax(out["V_voxel"] + v_gauss, dim=0).numpy().reshape(-1)


def diagnose(cfg, out, gt):
    """Per frame: where the anchors fall (the ground truth of their output voxels), how
    large V_gauss is against V_voxel where it reaches, and what it does to the labels."""
    u = cfg.upsample
    X, Y, Z = cfg.feature_grid
    Xo, Yo, Zo = cfg.output_grid
    p = out["P_anc"]
    x, y, z = p // (Y * Z), (p // Z) % Y, p % Z
    g = gt.reshape(Xo, Yo, Zo)
    blocks = [g[a * u:(a + 1) * u, b * u:(b + 1) * u, c * u:(c + 1) * u].reshape(-1)
              for a, b, c in zip(x.tolist(), y.tolist(), z.tolist())]
    anchor_gt = np.array([np.bincount(blk, minlength=256).argmax() for blk in blocks])
    # Anchors whose feature voxel holds any occupied output voxel (its majority may still
    # be empty or ignored: surfaces with unobserved insides).
    on_occupied = np.array([bool(((blk > 0) & (blk < 255)).any()) for blk in blocks])
    vg = out["V_gauss"].numpy().reshape(cfg.classes, -1)
    vv = out["V_voxel"].numpy().reshape(cfg.classes, -1)
    reach = np.abs(vg).sum(0) > 1e-6
    with_g = out["labels"].numpy().reshape(-1)
    without = vv.argmax(0)
    changed = (with_g != without) & (gt != 255)
    return {
        "anchors_in_empty": float((anchor_gt == 0).mean()),
        "anchors_in_ignored": float((anchor_gt == 255).mean()),
        "anchors_on_occupied": float(on_occupied.mean()),
        "anchors_in_fov": float(out["fov_mask"].numpy().reshape(-1)[p.numpy()].mean()),
        "gauss_reach": float(reach.mean()),
        "gauss_over_voxel_l1": float(np.abs(vg[:, reach]).sum() / max(np.abs(vv[:, reach]).sum(), 1e-12)),
        "labels_changed": float(changed.mean()),
        "changed_made_right": float(((with_g == gt) & changed).sum() / max(changed.sum(), 1)),
        "changed_made_wrong": float(((without == gt) & changed).sum() / max(changed.sum(), 1)),
    }


def load_model(path):
    sd, meta = st.load(path)
    cfg = config_from_dict(json.loads(meta["sphere.config"]))
    model = SPHERE(cfg)
    model.load_state_dict(sd)
    model.eval()
    return model, cfg


def positional_prior(ds, n):
    counts = None
    for seq, fr in ds.items:
        gt = ds.ground_truth(ds.seqs[seq], fr).reshape(-1)
        m = np.nonzero(gt != 255)[0]
        c = np.bincount(m * n + gt[m].astype(np.int64), minlength=gt.size * n).astype(np.int32)
        counts = c if counts is None else counts + c
    # voxels never valid in training -> empty (argmax of all zeros is class 0)
    return counts.reshape(-1, n).argmax(1).astype(np.uint8), len(ds.items)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="assets/model/small.safetensors")
    ap.add_argument("--data", default="out/synth_val")
    ap.add_argument("--sequences", default=None, help="comma-separated (default: every sequence)")
    ap.add_argument("--depth", default=None, help="DIR, velodyne or none (as the trainer)")
    ap.add_argument("--similarity", nargs="*", default=None,
                    help="also score with these similarities (cosine, dot): the same weights")
    ap.add_argument("--anchors", type=int, nargs="*", default=None)
    ap.add_argument("--prior-data", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--frames", type=int, default=0, help="use only the first N frames (0 = all)")
    ap.add_argument("--diagnose", action="store_true",
                    help="where the anchors fall, V_gauss against V_voxel, labels the Gaussians change")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, cfg = load_model(args.weights)
    N = cfg.classes
    root = D.DatasetRoot(args.data)
    names = args.sequences.split(",") if args.sequences else root.available()
    ds = D.SSCDataset(cfg, args.data, names, args.depth)
    frames = list(range(len(ds)))
    if args.frames:
        frames = frames[:args.frames]
    ks = args.anchors or [cfg.anchors]
    sims = [s for s in (args.similarity or []) if s != cfg.similarity]
    cms = {f"V_SSC K={k}": np.zeros((N, N), np.int64) for k in ks}
    for s_ in sims:
        cms[f"V_SSC K={ks[0]} similarity {s_}"] = np.zeros((N, N), np.int64)
    cms["V_voxel"] = np.zeros((N, N), np.int64)
    cms["baseline all-empty"] = np.zeros((N, N), np.int64)
    prior = None
    if args.prior_data:
        pds = D.SSCDataset(cfg, args.prior_data, D.DatasetRoot(args.prior_data).available(), "none")
        prior, nprior = positional_prior(pds, N)
        cms[f"baseline positional prior ({nprior} training frames)"] = np.zeros((N, N), np.int64)
    t_all = time.time()
    base_cfg = cfg
    diag = []
    for fi in frames:
        images, mats, pts, gt, (seq, fr) = ds[fi]
        gt = gt.numpy().reshape(-1)
        t0 = time.time()
        model.cfg = base_cfg.replace(anchors=ks[0])
        with torch.no_grad():
            out = model(images, mats, pts)
        cms[f"V_SSC K={ks[0]}"] += confusion(out["labels"].numpy().reshape(-1), gt, N)
        vv = torch.argmax(out["V_voxel"], dim=0).numpy().reshape(-1)
        cms["V_voxel"] += confusion(vv, gt, N)
        if args.diagnose:
            diag.append(diagnose(cfg, out, gt))
        if fi == 0:  # labels_with_k reproduces the full forward's labels
            assert np.array_equal(labels_with_k(model, base_cfg.replace(anchors=ks[0]), out),
                                  out["labels"].numpy().reshape(-1))
        for k in ks[1:]:
            # the reference forward's anchor/Gaussian/splatting lines with another K,
            # on the same F_fused / M_sim / V_voxel (the stages K does not change)
            cms[f"V_SSC K={k}"] += confusion(labels_with_k(model, base_cfg.replace(anchors=k), out), gt, N)
        for s_ in sims:
            model.cfg = base_cfg.replace(anchors=ks[0], similarity=s_)
            with torch.no_grad():
                o2 = model(images, mats, pts)
            cms[f"V_SSC K={ks[0]} similarity {s_}"] += confusion(o2["labels"].numpy().reshape(-1), gt, N)
        model.cfg = base_cfg
        cms["baseline all-empty"] += confusion(np.zeros_like(gt), gt, N)
        if prior is not None:
            cms[[k for k in cms if k.startswith("baseline positional")][0]] += confusion(prior, gt, N)
        print(f"{seq}/{fr:06d}: {time.time() - t0:.1f} s", flush=True)
    res = {"weights": args.weights, "data": args.data, "depth": ds.depth.label(),
           "frames": len(frames),
           "diagnosis": {k: float(np.mean([d[k] for d in diag])) for k in diag[0]} if diag else None,
           "seconds": round(time.time() - t_all, 1), "results": {k: metrics(v) for k, v in cms.items()}}
    if res["diagnosis"]:
        print("diagnosis: " + ", ".join(f"{k} {v:.4f}" for k, v in res["diagnosis"].items()))
    for name, m in res["results"].items():
        print(f"{name:45s} SC IoU {100 * m['sc_iou']:6.2f} (P {100 * m['sc_precision']:5.1f} "
              f"R {100 * m['sc_recall']:5.1f})  mIoU {100 * m['miou']:6.2f}")
    main_key = f"V_SSC K={ks[0]}"
    print(f"per class ({main_key}):")
    for c, v in res["results"][main_key]["iou"].items():
        print(f"  {c:14s} {100 * v:6.2f}  gt voxels {res['results'][main_key]['present_gt'][c]}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
