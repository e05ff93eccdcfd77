#!/usr/bin/env python3
"""Labels of one frame by the PyTorch reference, for engine-vs-reference checks of a
trained model (tests/fixtures/small/):

    .venv-ref/bin/python tools/reference/predict.py --weights assets/model/small.safetensors \
        --sequence assets/demo/sequences/00 --frame 0 --out tests/fixtures/small/demo_000000_labels.bin

Writes the output-grid classes as raw uint8 (x, y, z order, z fastest) and prints the
class histogram. Runs single-threaded with deterministic algorithms.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from sphere_ref import kitti, st  # noqa: E402
from sphere_ref.config import config_from_dict  # noqa: E402
from sphere_ref.model import SPHERE  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    tensors, meta = st.load(args.weights)
    cfg = config_from_dict(json.loads(meta["sphere.config"]))
    model = SPHERE(cfg)
    model.load_state_dict({k: v.to(torch.float32) for k, v in tensors.items()}, strict=True)
    model.eval()
    images, mats, points = kitti.load_frame(cfg, args.sequence, args.frame)
    with torch.no_grad():
        out = model(images, mats, points)
    labels = out["labels"].to(torch.uint8).numpy()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    labels.tofile(args.out)
    hist = np.bincount(labels.ravel(), minlength=cfg.classes)
    print(f"{args.out}: {labels.shape} labels; histogram {hist.tolist()}")


if __name__ == "__main__":
    main()
