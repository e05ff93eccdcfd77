#!/usr/bin/env python3
"""Time the PyTorch reference of SPHERE per stage, on the engine's synthetic frame.

    .venv-ref/bin/python tools/bench_torch.py --config small --weights W.safetensors \
        --threads 2 [--runs 3] [--json] [--flops] [--no-mkldnn]

The torch side of `sphere bench model`: same config, same weights (the file written by
`sphere bench model --write-weights W`, loaded with load_state_dict(strict=True)), the
same stage names, the same JSON shape. Per stage: the median over --runs timed forward
passes after one untimed warm-up, with torch.set_num_threads(--threads), eval mode,
torch.no_grad(). Stages are the reference's `forward(timings=...)` wall-clock ticks;
its last two ("SH expansion + splatting", "voxel head + argmax") are merged into the
engine's "SH expansion + splatting + head". The image normalisation (uint8 -> f32,
ImageNet mean/std) is counted in "image encoder", as the engine does it on the device.
median_seconds is the median wall time of normalisation + forward.

Input frame: a Python copy of src/model/synthetic.rs (seed 7): KITTI seq-00 P2 with its
first 8 values scaled by H/370, Tr, poses 1 m apart along cam0 z, the same textured
image (same splitmix64 noise) and the same 60k ground/wall points. The content affects
only the anchors and thus the splatting cost, marginally.

Memory: peak resident set (VmHWM) of the process, and the resident set just before the
first forward (python + torch libraries + weights + inputs), so the difference is what
the forward passes added.

OpenMP: OMP_WAIT_POLICY=PASSIVE by default (--omp-wait): on a shared machine with more
runnable threads than cores, libgomp's default spin-waiting made torch's 2-thread run of
`tiny` 5x slower than its 1-thread run; passive waits (sleeping, like llvmpipe's worker
threads) give torch its best time there. On an idle machine `--omp-wait inherit` may be
a little faster.

Without --weights the model gets sphere_ref.init's seeded weights (same cost).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

# libgomp reads OMP_WAIT_POLICY once, when torch loads: decide before the import.
_pre = argparse.ArgumentParser(add_help=False)
_pre.add_argument("--omp-wait", choices=["passive", "active", "inherit"], default="passive")
OMP_WAIT = _pre.parse_known_args()[0].omp_wait
if OMP_WAIT != "inherit":
    os.environ["OMP_WAIT_POLICY"] = OMP_WAIT.upper()

import torch  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "reference"))

from sphere_ref import SPHERE, geometry, load_config, st  # noqa: E402
from sphere_ref.config import config_from_dict  # noqa: E402
from sphere_ref.model import normalize_image  # noqa: E402

# Engine stage names (src/model/stages.rs), in order.
STAGES = ["image encoder", "lifting", "depth branch + fuse", "voxel branch",
          "TPV branch + aggregation", "similarity, top-K, MLP_GS",
          "SH expansion + splatting + head"]
MERGE = {"SH expansion + splatting": STAGES[6], "voxel head + argmax": STAGES[6]}

# src/model/synthetic.rs
KITTI_00_P2 = [718.856, 0.0, 607.1928, 45.38225, 0.0, 718.856, 185.2157, -0.1130887,
               0.0, 0.0, 1.0, 0.003779761]
KITTI_00_TR = [
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
    [0.0, 0.0, 0.0, 1.0],
]


def random_values(n: int, seed: int) -> np.ndarray:
    """src/selfcheck.rs random_values: splitmix64 -> f32 in [-1, 1)."""
    with np.errstate(over="ignore"):
        s = np.uint64(seed) + np.arange(1, n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
        z = s
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (((z >> np.uint64(40)).astype(np.float32) / np.float32(1 << 24)) * np.float32(2.0)
            - np.float32(1.0))


def synthetic_frame(cfg, seed: int = 7):
    """(uint8 images [H, W, 3] per offset, f64 projections per offset, points [P, 4])."""
    h, w = cfg.image_height, cfg.image_width
    s = h / 370.0
    p2 = np.array(KITTI_00_P2, dtype=np.float64)
    p2[:8] *= s
    back = max([-f for f in cfg.frames] + [0])
    poses = []
    for i in range(back + 1):
        m = np.eye(4)
        m[2, 3] = float(i)  # cam0 z is forward
        poses.append(m)
    calib = {"P2": p2.reshape(3, 4), "Tr": np.array(KITTI_00_TR, dtype=np.float64)}
    mats = geometry.projection_matrices(cfg, calib, poses, back)
    noise = random_values(h * w * 3, seed).reshape(h, w, 3)
    r = np.arange(h)[:, None]
    c = np.arange(w)[None, :]
    images = []
    for t, m in enumerate(mats):
        if m is None:
            images.append(None)
            continue
        stripe = (90.0 + 40.0 * (((c + 7 * t) // 16) % 2)).astype(np.float32)
        base = np.where(r < h // 2, np.float32(170.0), stripe).astype(np.float32)
        px = np.clip(base[:, :, None] + np.float32(40.0) * noise, 0.0, 255.0).astype(np.uint8)
        images.append(torch.from_numpy(px))
    jit = random_values(2 * 200 * 300, seed + 1).reshape(200, 300, 2)
    i = np.arange(200, dtype=np.float32)[:, None]
    j = np.arange(300, dtype=np.float32)[None, :]
    x = np.float32(0.25) * i + np.float32(0.1) * jit[:, :, 0]
    y = np.broadcast_to(np.float32(-25.0) + j / np.float32(6.0), x.shape)
    wall = np.abs(y) > 12.0
    zw = np.broadcast_to(np.float32(-1.7) + np.float32(0.03) * (np.arange(200) % 100)
                         .astype(np.float32)[:, None], x.shape)
    zg = np.float32(-1.7) + np.float32(0.05) * jit[:, :, 1]
    z = np.where(wall, zw, zg)
    pts = np.stack([x, y, z, np.full_like(x, 0.5)], -1).reshape(-1, 4).astype(np.float32)
    return images, mats, torch.from_numpy(pts)


def rss_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def load_model(cfg_name: str, weights: str | None):
    cfg = load_config(cfg_name)
    model = SPHERE(cfg)
    if weights:
        tensors, meta = st.load(weights)
        if "sphere.config" in meta:
            wcfg = config_from_dict(json.loads(meta["sphere.config"]))
            if wcfg.to_dict() != cfg.to_dict():
                sys.exit(f"{weights} was written for config {wcfg.to_dict()}, not "
                         f"{cfg.to_dict()}")
        model.load_state_dict(tensors, strict=True)
    else:
        from sphere_ref.init import init_parameters
        init_parameters(model, 0)
    model.eval()
    return cfg, model


def one_pass(model, cfg, images_u8, mats, pts):
    tm = {}
    t0 = time.perf_counter()
    images = [None if im is None else normalize_image(im, cfg.image_height, cfg.image_width)
              for im in images_u8]
    t1 = time.perf_counter()
    with torch.no_grad():
        model(images, mats, pts, timings=tm)
    total = time.perf_counter() - t0
    st_ = {s: 0.0 for s in STAGES}
    st_["image encoder"] += t1 - t0
    for k, v in tm.items():
        st_[MERGE.get(k, k)] += v
        if k in MERGE:
            st_[k] = v  # also the reference's own split of the last stage
    return total, st_


def count_flops(model, cfg, images_u8, mats, pts):
    """GFLOP per engine stage (conv/matmul only, torch FlopCounterMode)."""
    sys.path.insert(0, os.path.join(HERE, "reference"))
    from profile_full import flops_per_stage
    images = [None if im is None else normalize_image(im, cfg.image_height, cfg.image_width)
              for im in images_u8]
    per, _, _ = flops_per_stage(model, (images, mats, pts))
    out = {s: 0.0 for s in STAGES}
    for k, v in per.items():
        out[MERGE.get(k, k)] += v / 1e9
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="small", help="config name (full, small, tiny) or path")
    ap.add_argument("--weights", default=None, help="safetensors (sphere bench --write-weights)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3, help="timed runs after one warm-up")
    ap.add_argument("--json", action="store_true", help="print JSON (engine bench shape)")
    ap.add_argument("--flops", action="store_true",
                    help="also count conv/matmul GFLOP per stage (one extra forward)")
    ap.add_argument("--no-mkldnn", action="store_true", help="torch.backends.mkldnn off")
    ap.add_argument("--omp-wait", choices=["passive", "active", "inherit"], default="passive",
                    help="OMP_WAIT_POLICY for torch's OpenMP threads (default passive: on a "
                         "shared, oversubscribed machine libgomp's spinning waits make 2 "
                         "threads several times slower than 1; inherit = leave the "
                         "environment as it is)")
    a = ap.parse_args()

    torch.set_num_threads(a.threads)
    torch.set_num_interop_threads(1)
    if a.no_mkldnn:
        torch.backends.mkldnn.enabled = False
    t0 = time.perf_counter()
    cfg, model = load_model(a.config, a.weights)
    frame = synthetic_frame(cfg)
    build = time.perf_counter() - t0
    rss_before = rss_kib("VmRSS")

    first, _ = one_pass(model, cfg, *frame)
    totals, stages = [], {s: [] for s in STAGES + list(MERGE)}
    for _ in range(max(1, a.runs)):
        tot, st_ = one_pass(model, cfg, *frame)
        totals.append(tot)
        for s in stages:
            stages[s].append(st_[s])
    peak = rss_kib("VmHWM")
    flops = count_flops(model, cfg, *frame) if a.flops else {}

    med = {s: statistics.median(v) for s, v in stages.items()}
    backend = (f"torch {torch.__version__} CPU, {a.threads} threads, "
               f"mkldnn {'on' if torch.backends.mkldnn.enabled else 'off'}, "
               f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}")
    out = {
        "config": cfg.name, "backend": backend, "build_seconds": build,
        "first_run_seconds": first, "median_seconds": statistics.median(totals),
        "runs": a.runs,
        "stages": [{"stage": s, "seconds": med[s], "gflop": flops.get(s)} for s in STAGES],
        "reference_split": {s: med[s] for s in MERGE},
        "threads": a.threads,
        "peak_rss_bytes": peak * 1024,
        "rss_before_forward_bytes": rss_before * 1024,
        "weight_bytes": sum(t.numel() * t.element_size() for t in model.state_dict().values()),
        "loadavg_1min": os.getloadavg()[0],
    }
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"config {cfg.name} on {backend}: build {build:.2f} s, first run {first:.2f} s")
    print(f"{'stage':34s} {'ms':>10s} {'share':>7s}" + (f" {'GFLOP':>9s} {'GFLOP/s':>9s}"
                                                      if flops else ""))
    tot_st = sum(med[s] for s in STAGES)
    for s in STAGES:
        row = f"{s:34s} {med[s] * 1e3:10.1f} {100 * med[s] / tot_st:6.1f}%"
        if flops:
            row += f" {flops[s]:9.2f} {flops[s] / med[s]:9.2f}"
        print(row)
        if s == STAGES[6]:
            print("    (" + ", ".join(f"{k} {med[k] * 1e3:.1f} ms" for k in MERGE) + ")")
    print(f"{'total (median of ' + str(a.runs) + ')':34s} {out['median_seconds'] * 1e3:10.1f}")
    print(f"peak RSS {peak / 2**20:.3f} GiB (before the first forward {rss_before / 2**20:.3f}"
          f" GiB); weights {out['weight_bytes'] / 2**20:.1f} MiB; "
          f"1-min load average {out['loadavg_1min']:.2f}")


if __name__ == "__main__":
    main()
