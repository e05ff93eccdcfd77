#!/usr/bin/env python3
"""Parameter count, FLOPs per stage and CPU time of one frame for a config (default
`full`), with the PyTorch reference.

    .venv-ref/bin/python tools/reference/profile_full.py [--config full] [--threads 2 1]
        [--json out.json]

Inputs: the real SemanticKITTI 00 calibration and poses of frames 0, 3, 6, 9, 12 (the
full config's offsets 0, -3, -6, -9, -12 around current frame 12), the real image
00/000005 for every frame (content does not change the cost), the real velodyne scan 0.
Weights: sphere_ref.init with seed 0, no BN calibration (cost does not depend on it).

FLOPs come from torch.utils.flop_counter.FlopCounterMode, which counts convolutions and
matrix products (2 FLOPs per multiply-accumulate) and nothing else; the elementwise
work it does not see (BN, ReLU, pooling, grid_sample, interpolation, LayerNorm, softmax,
the splatting's exp/SH/accumulate) is estimated analytically and reported separately.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from sphere_ref import geometry, kitti, load_config  # noqa: E402
from sphere_ref.config import REPO_ROOT  # noqa: E402
from sphere_ref.init import build  # noqa: E402
from sphere_ref.model import normalize_image  # noqa: E402
from sphere_ref.splat import gaussian_box  # noqa: E402

DATA = os.environ.get("SPHERE_DATA", os.path.join(REPO_ROOT, "..", "shared", "data"))
SEQ00 = os.path.join(DATA, "semantickitti", "sequences", "00")

STAGE_OF_MODULE = {
    "image": "image encoder",
    "depth": "depth branch + fuse",
    "lift": "depth branch + fuse",
    "voxel": "voxel branch",
    "tpv": "TPV branch + aggregation",
    "gs": "similarity, top-K, MLP_GS",
    "ssh": "SH expansion + splatting",
    "head": "voxel head + argmax",
}
STAGES = ["image encoder", "lifting", "depth branch + fuse", "voxel branch",
          "TPV branch + aggregation", "similarity, top-K, MLP_GS",
          "SH expansion + splatting", "voxel head + argmax"]


def inputs(cfg):
    calib = geometry.read_calib(os.path.join(SEQ00, "calib.txt"))
    poses = geometry.read_poses(os.path.join(SEQ00, "poses.txt"))
    cur = -min(cfg.frames)
    mats = geometry.projection_matrices(cfg, calib, poses, cur)
    img = kitti.read_image(os.path.join(SEQ00, "image_2", "000005.png"))
    im = normalize_image(img, cfg.image_height, cfg.image_width)
    images = [im.clone() for _ in cfg.frames]
    pts = kitti.read_points(os.path.join(SEQ00, "velodyne", "000000.bin"))
    return images, mats, pts


def param_counts(model):
    res = {}
    for name, p in model.named_parameters():
        top = name.split(".")[0]
        res[top] = res.get(top, 0) + p.numel()
    return res


def flops_per_stage(model, args):
    fc = FlopCounterMode(display=False)
    with torch.no_grad(), fc:
        out = model(*args)
    counts = fc.get_flop_counts()
    total = sum(counts.get("Global", {}).values())
    per = {s: 0 for s in STAGES}
    for mod, ops in counts.items():
        parts = mod.split(".")
        # count each tracked module whose parent is not tracked itself (modules are only
        # tracked when called: model.tpv is never called, model.tpv.xy is)
        ancestors = [".".join(parts[:i]) for i in range(2, len(parts))]
        if (len(parts) >= 2 and parts[1] in STAGE_OF_MODULE
                and not any(x in counts for x in ancestors)):
            per[STAGE_OF_MODULE[parts[1]]] += sum(ops.values())
    # matmuls outside any module (the splatting's R^T d; similarity has none)
    per["SH expansion + splatting"] += total - sum(per.values())
    return per, total, out


def uncounted_estimate(cfg, out):
    """Rough FLOPs of the elementwise work FlopCounterMode does not count."""
    X, Y, Z = cfg.feature_grid
    V = X * Y * Z
    C, N, J, u = cfg.channels, cfg.classes, cfg.sh_coeffs, cfg.upsample
    Vo = V * u ** 3
    est = {}
    est["lifting"] = len(cfg.frames) * V * (20 + 8 * C)  # projection + bilinear
    # splatting: evaluated (voxel, Gaussian) pairs x (rotation 15 + q 9 + norm/dir 10 +
    # SH ~2J + N*(2J+2) + exp ~10)
    pairs = 0
    for m, s in zip(out["G_mean"].tolist(), out["G_scale"].tolist()):
        lo, hi = gaussian_box(m, 3 * max(s), u, cfg.output_grid)
        pairs += math.prod(max(0, h - l) for l, h in zip(lo, hi))
    est["SH expansion + splatting"] = pairs * (45 + 2 * J + N * (2 * J + 2))
    # head: trilinear (7 lerps x 3 FLOPs per channel) + LayerNorm (~8 per channel) + argmax
    est["voxel head + argmax"] = Vo * C * (21 + 8) + Vo * N * 2
    # BN + ReLU + residual adds at feature resolution, roughly 4 FLOPs per element
    est["voxel branch"] = 4 * C * V * (4 + 3 * 2 / 8 + 3 * 2 / 64)
    return est, pairs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="full")
    ap.add_argument("--threads", type=int, nargs="*", default=[2, 1])
    ap.add_argument("--repeat", type=int, default=2,
                    help="forward passes per thread count; the fastest is reported")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    cfg = load_config(a.config)
    model = build(cfg, 0)
    args = inputs(cfg)
    report = {"config": cfg.name, "torch": torch.__version__}
    pc = param_counts(model)
    report["parameters"] = pc
    report["parameters_total"] = sum(pc.values())
    bufs = sum(b.numel() for b in model.buffers())
    report["bn_running_stat_values"] = bufs

    torch.set_num_threads(max(a.threads) if a.threads else 2)
    per, total, out = flops_per_stage(model, args)
    report["flops_counted"] = per
    report["flops_counted_total"] = total
    est, pairs = uncounted_estimate(cfg, out)
    report["flops_uncounted_estimate"] = est
    report["splat_pairs"] = pairs
    report["fov_share"] = float(out["fov_mask"].float().mean())
    del out

    report["time_s"] = {}
    for th in a.threads:
        torch.set_num_threads(th)
        runs = []
        for _ in range(a.repeat):
            tm = {}
            load0 = os.getloadavg()[0]
            c0 = time.process_time()
            t0 = time.perf_counter()
            with torch.no_grad():
                o = model(*args, timings=tm)
            dt = time.perf_counter() - t0
            cpu = time.process_time() - c0
            del o
            runs.append({"total": dt, "process_cpu": cpu, "stages": tm,
                         "loadavg_1min_before": load0})
            print(f"threads {th}: wall {dt:.1f} s, process CPU {cpu:.1f} s "
                  f"(1-min load average before: {load0:.2f})", flush=True)
        best = min(runs, key=lambda r: r["total"])
        best["all_totals"] = [r["total"] for r in runs]
        report["time_s"][str(th)] = best

    # table
    print(f"\nconfig {cfg.name}: parameters {report['parameters_total'] / 1e6:.3f} M")
    for k, v in pc.items():
        print(f"  {k:8s} {v / 1e6:8.3f} M")
    print(f"\n{'stage':32s} {'GFLOPs (counted)':>17s} {'GFLOPs (est. other)':>20s}"
          + "".join(f" {'s @' + t + 'thr':>9s}" for t in report["time_s"]))
    for s in STAGES:
        row = f"{s:32s} {per[s] / 1e9:17.2f} {est.get(s, 0) / 1e9:20.2f}"
        for t in report["time_s"]:
            row += f" {report['time_s'][t]['stages'].get(s, 0):9.2f}"
        print(row)
    row = f"{'total':32s} {total / 1e9:17.2f} {sum(est.values()) / 1e9:20.2f}"
    for t in report["time_s"]:
        row += f" {report['time_s'][t]['total']:9.2f}"
    print(row)
    import resource
    report["max_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    print(f"peak resident memory {report['max_rss_gib']:.2f} GiB")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
