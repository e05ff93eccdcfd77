"""OpenCV's StereoSGBM next to `sphere stereo` on the same pairs: KITTI D1 error against
ground-truth depth, density, and time per pair.

    .venv-synth/bin/pip install opencv-python-headless numpy pillow
    sphere stereo --data ROOT --sequences 00 --out OURS --write disparity --eval
    sphere bench stereo --width 1226 --height 370          # our time per 1226x370 pair
    .venv-synth/bin/python tools/stereo/compare_opencv.py --data ROOT --sequence 00 \
        --ours OURS [--frames 0 1 2] [--threads 1 2] [--crop 1226x370] [--runs 3] [--json F]

D1 (KITTI): a pixel with ground truth is bad when |d - d_gt| > 3 px and > 5 % of d_gt,
with d_gt = f B / z from calib.txt (P2, P3) and depth/NNNNNN.png (metres x 256).
"D1 valid" counts estimated pixels only; "D1 all" counts a missing estimate as bad.
Timing is StereoSGBM.compute on the top-left crop (KITTI's 1226x370 by default), the
median of --runs after one warm-up, per thread count (cv2.setNumThreads).
"""
from __future__ import annotations

import argparse
import json
import os
import time

import cv2
import numpy as np
from PIL import Image


def read_calib(path: str) -> tuple[float, float]:
    mats = {}
    with open(path) as f:
        for line in f:
            if ":" in line:
                k, v = line.split(":", 1)
                vals = v.split()
                if len(vals) == 12:
                    mats[k.strip()] = np.array([float(x) for x in vals]).reshape(3, 4)
    p2, p3 = mats["P2"], mats["P3"]
    fx = p2[0, 0]
    tx = lambda p: (p[0, 3] - p[0, 2] * p[2, 3]) / p[0, 0]  # noqa: E731
    return fx, tx(p2) - tx(p3)


def d1(disp: np.ndarray, depth: np.ndarray, fb: float) -> dict:
    gt = depth > 0
    est = gt & (disp >= 0)
    t = np.where(gt, fb / np.maximum(depth, 1e-6), 0)
    err = np.abs(disp - t)
    bad = est & (err > 3) & (err > 0.05 * t)
    n_gt, n_est, n_bad = int(gt.sum()), int(est.sum()), int(bad.sum())
    return {"ground_truth": n_gt, "estimated": n_est, "bad": n_bad}


def summary(c: dict) -> dict:
    return {
        "d1_valid": c["bad"] / max(c["estimated"], 1),
        "d1_all": (c["bad"] + c["ground_truth"] - c["estimated"]) / max(c["ground_truth"], 1),
        "density": c["estimated"] / max(c["ground_truth"], 1),
    }


def sgbm(num_disp: int, block: int) -> cv2.StereoSGBM:
    # OpenCV's documented penalty choice for 1-channel images: 8 / 32 x block area.
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num_disp,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=0,
        mode=cv2.STEREO_SGBM_MODE_SGBM,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--sequence", default="00")
    ap.add_argument("--ours", help="`sphere stereo --write disparity` output root")
    ap.add_argument("--frames", type=int, nargs="*")
    ap.add_argument("--disparities", type=int, default=192)
    ap.add_argument("--block", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--crop", default="1226x370")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json")
    a = ap.parse_args()

    seq = os.path.join(a.data, "sequences", a.sequence)
    fx, base = read_calib(os.path.join(seq, "calib.txt"))
    fb = fx * base
    frames = a.frames
    if not frames:
        frames = sorted(int(f[:-4]) for f in os.listdir(os.path.join(seq, "image_3")) if f.endswith(".png"))
    matcher = sgbm(a.disparities, a.block)
    tot = {"opencv": {"ground_truth": 0, "estimated": 0, "bad": 0}, "sphere": {"ground_truth": 0, "estimated": 0, "bad": 0}}
    rows = []
    for f in frames:
        name = f"{f:06d}.png"
        left = cv2.imread(os.path.join(seq, "image_2", name), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(os.path.join(seq, "image_3", name), cv2.IMREAD_GRAYSCALE)
        depth = np.array(Image.open(os.path.join(seq, "depth", name))).astype(np.float32) / 256.0
        raw = matcher.compute(left, right).astype(np.float32) / 16.0
        ocv = np.where(raw >= 0, raw, -1.0)  # OpenCV marks invalid with minDisparity - 1
        row = {"frame": f, "opencv": d1(ocv, depth, fb)}
        if a.ours:
            ours_png = np.array(Image.open(os.path.join(a.ours, "sequences", a.sequence, "disparity", name)))
            ours = np.where(ours_png > 0, ours_png.astype(np.float32) / 256.0, -1.0)
            row["sphere"] = d1(ours, depth, fb)
        for k in tot:
            if k in row:
                for c in tot[k]:
                    tot[k][c] += row[k][c]
        rows.append(row)
        print(f"frame {f}: opencv D1 {100 * summary(row['opencv'])['d1_valid']:.2f} %"
              + (f", sphere D1 {100 * summary(row['sphere'])['d1_valid']:.2f} %" if "sphere" in row else ""))

    cw, ch = (int(v) for v in a.crop.split("x"))
    left = cv2.imread(os.path.join(seq, "image_2", f"{frames[0]:06d}.png"), cv2.IMREAD_GRAYSCALE)[:ch, :cw]
    right = cv2.imread(os.path.join(seq, "image_3", f"{frames[0]:06d}.png"), cv2.IMREAD_GRAYSCALE)[:ch, :cw]
    timing = {}
    for n in a.threads:
        cv2.setNumThreads(n)
        matcher.compute(left, right)
        ts = []
        for _ in range(a.runs):
            t0 = time.perf_counter()
            matcher.compute(left, right)
            ts.append(time.perf_counter() - t0)
        timing[n] = float(np.median(ts))

    print()
    print(f"| matcher | D1 valid | D1 all | density |")
    print("|---|---:|---:|---:|")
    for k in tot:
        if tot[k]["ground_truth"]:
            s = summary(tot[k])
            label = "OpenCV StereoSGBM (block %d, MODE_SGBM)" % a.block if k == "opencv" else "sphere stereo"
            print(f"| {label} | {100 * s['d1_valid']:.2f} % | {100 * s['d1_all']:.2f} % | {100 * s['density']:.1f} % |")
    print()
    for n, t in timing.items():
        print(f"OpenCV StereoSGBM {cw}x{ch}, {a.disparities} disparities, {n} thread(s): {1000 * t:.1f} ms a pair")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"frames": rows, "total": {k: {**tot[k], **summary(tot[k])} for k in tot if tot[k]["ground_truth"]},
                       "opencv_seconds": timing, "crop": [cw, ch]}, f, indent=1)


if __name__ == "__main__":
    main()
