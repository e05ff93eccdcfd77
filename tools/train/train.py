"""Train the reference SPHERE model (tools/reference) with the loss of SPEC section 4.6.

    nice -n 10 .venv-ref/bin/python tools/train/train.py --data out/synth_train \
        --out out/train --iters 1500 [--resume]

Batch 1 (one frame), BatchNorm in train mode (momentum 0.1 while training; the
reference's modules use momentum 1 for its calibration pass), AdamW (weight decay 1e-2),
linear warm-up then cosine decay. Losses at `--samples` random valid output voxels per
step plus the u^3 output voxels of every anchor (for L_align); see forward.py.
Writes out/train/log.csv, out/train/ckpt.pt (every --ckpt-every iterations and at the
end; atomic rename), out/train/class_weights.json.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import data  # noqa: E402  (puts tools/reference on sys.path)
import forward as fw  # noqa: E402
import losses as L  # noqa: E402
from sphere_ref.config import load_config  # noqa: E402
from sphere_ref.init import init_parameters  # noqa: E402
from sphere_ref.model import BN, SPHERE  # noqa: E402

COLS = ["iter", "time_s", "lr", "loss", "ce", "lovasz", "scal_sem", "scal_geo", "orth", "align",
        "sc_iou_s", "miou_s", "seq", "frame"]


def lr_at(it, args):
    if it < args.warmup:
        return args.lr * (it + 1) / args.warmup
    p = min(1.0, (it - args.warmup) / max(1, args.iters - args.warmup))
    return args.lr_min + 0.5 * (args.lr - args.lr_min) * (1 + math.cos(math.pi * p))


def class_weights(frames, cache, n):
    counts = np.zeros(n, dtype=np.int64)
    for seq, fr in frames:
        gt = cache.get(seq, fr)[3].numpy().reshape(-1)
        counts += np.bincount(gt[gt != 255], minlength=n)[:n]
    w = 1.0 / np.log(np.maximum(counts, 1) + 1.001)  # MonoScene: 1 / log(freq + 0.001)
    return counts, w


def step_metrics(pred, tgt, n):
    cm = torch.bincount(tgt.long() * n + pred, minlength=n * n).view(n, n)
    occ_tp = cm[1:, 1:].sum().item()
    fp = cm[0, 1:].sum().item()
    fn = cm[1:, 0].sum().item()
    sc = occ_tp / max(occ_tp + fp + fn, 1)
    tp = cm.diag()[1:].double()
    iou = tp / (cm.sum(0)[1:] + cm.sum(1)[1:] - cm.diag()[1:]).double().clamp(min=1)
    present = cm.sum(1)[1:] > 0
    miou = iou[present].mean().item() if present.any() else 0.0
    return sc, miou


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="small")
    ap.add_argument("--data", default="out/synth_train")
    ap.add_argument("--out", default="out/train")
    ap.add_argument("--iters", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-min", type=float, default=1e-5)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--wd", type=float, default=1e-2)
    ap.add_argument("--samples", type=int, default=200000)
    ap.add_argument("--ckpt-every", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-minutes", type=float, default=1e9)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--no-class-weights", action="store_true")
    ap.add_argument("--rescan-every", type=int, default=100,
                    help="re-list the data folder (frames generated while training)")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    os.makedirs(args.out, exist_ok=True)
    cfg = load_config(args.config)
    N = cfg.classes
    lut = data.completion_lut()
    cache = data.FrameCache(cfg, lut)
    frames = data.list_frames(args.data)
    assert frames, f"no frames under {args.data}"
    print(f"{len(frames)} training frames", flush=True)

    model = SPHERE(cfg)
    init_parameters(model, seed=args.seed, ssh_gain=1.0)
    for m in model.modules():
        if isinstance(m, BN):
            m.momentum = 0.1
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.wd)
    start = 0
    ckpt_path = os.path.join(args.out, "ckpt.pt")
    wpath = os.path.join(args.out, "class_weights.json")
    if args.resume and os.path.exists(ckpt_path):
        ck = torch.load(ckpt_path, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        start = ck["iter"]
        torch.set_rng_state(ck["rng"])
        print(f"resumed at iteration {start}", flush=True)
    if os.path.exists(wpath) and args.resume:
        cw = torch.tensor(json.load(open(wpath))["weights"], dtype=torch.float32)
    else:
        t0 = time.time()
        counts, w = class_weights(frames, cache, N)
        json.dump({"frames": len(frames), "counts": counts.tolist(), "weights": w.tolist()},
                  open(wpath, "w"), indent=1)
        cw = torch.tensor(w, dtype=torch.float32)
        print(f"class weights from {len(frames)} frames ({time.time() - t0:.1f} s): "
              + " ".join(f"{x:.3f}" for x in w), flush=True)
    if args.no_class_weights:
        cw = None

    log_path = os.path.join(args.out, "log.csv")
    new_log = not (args.resume and os.path.exists(log_path))
    logf = open(log_path, "w" if new_log else "a", newline="")
    log = csv.writer(logf)
    if new_log:
        log.writerow(COLS)
    g = torch.Generator().manual_seed(args.seed + 1)
    order = []
    model.train()
    t_start = time.time()
    time_base = 0.0
    if not new_log:
        rows = list(csv.reader(open(log_path)))
        if len(rows) > 1:
            time_base = float(rows[-1][1])

    def save(it):
        tmp = ckpt_path + ".tmp"
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "iter": it,
                    "rng": torch.get_rng_state(), "args": vars(args)}, tmp)
        os.replace(tmp, ckpt_path)

    it = start
    while it < args.iters:
        if it % args.rescan_every == 0 and it > start:
            nf = data.list_frames(args.data)
            if len(nf) != len(frames):
                print(f"now {len(nf)} training frames", flush=True)
                frames = nf
                order = []
        if not order:
            order = torch.randperm(len(frames), generator=g).tolist()
        seq, fr = frames[order.pop()]
        lr = lr_at(it, args)
        for pg in opt.param_groups:
            pg["lr"] = lr
        t0 = time.time()
        images, mats, pts, gt = cache.get(seq, fr)
        gt = gt.reshape(-1)
        valid = (gt != 255).nonzero().squeeze(1)
        samp = valid[torch.randperm(valid.numel(), generator=g)[:args.samples]]

        t = fw.trunk(model, images, mats, pts)
        anc = fw.anchor_output_voxels(cfg, t["p_anc"])
        U, inv = torch.unique(torch.cat([samp, anc]), return_inverse=True)
        pos_s, pos_a = inv[:samp.numel()], inv[samp.numel():]
        v_vox = fw.head_at(model, t["f_fused"], U)
        v_gs = fw.splat_at(cfg, t, U)
        logits = v_vox[pos_s] + v_gs[pos_s]
        tgt = gt[samp].long()
        probs = torch.softmax(logits, dim=1)
        l_ce = L.ce_loss(logits, tgt, cw)
        l_lov = L.lovasz_softmax(probs, tgt)
        l_sem = L.sem_scal_loss(probs, tgt)
        l_geo = L.geo_scal_loss(probs, tgt)
        l_orth = L.orth_loss(model.ssh.expand.weight)
        l_align = L.align_loss(v_vox[pos_a], v_gs[pos_a])
        loss = l_ce + l_lov + l_sem + l_geo + l_orth + l_align
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        it += 1
        with torch.no_grad():
            sc, miou = step_metrics(logits.argmax(1), tgt, N)
        el = time_base + time.time() - t_start
        log.writerow([it, f"{el:.1f}", f"{lr:.3e}", f"{loss.item():.5f}", f"{l_ce.item():.5f}",
                      f"{l_lov.item():.5f}", f"{l_sem.item():.5f}", f"{l_geo.item():.5f}",
                      f"{l_orth.item():.3e}", f"{l_align.item():.5f}", f"{sc:.4f}", f"{miou:.4f}",
                      os.path.basename(seq), fr])
        logf.flush()
        if it % 10 == 0 or it <= 3:
            print(f"it {it} {time.time() - t0:.2f}s/it lr {lr:.2e} loss {loss.item():.4f} "
                  f"ce {l_ce.item():.4f} lov {l_lov.item():.4f} sem {l_sem.item():.4f} "
                  f"geo {l_geo.item():.4f} align {l_align.item():.4f} sc {sc:.3f} miou {miou:.3f}",
                  flush=True)
        if it % args.ckpt_every == 0:
            save(it)
        if (time.time() - t_start) / 60 > args.max_minutes:
            print(f"time budget reached at iteration {it}", flush=True)
            break
    save(it)
    print(f"done: {it} iterations, {time_base + time.time() - t_start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
