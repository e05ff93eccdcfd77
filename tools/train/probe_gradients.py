"""Which gradient reaches the Gaussian branch: the SPEC section 4.6 loss (no class
weights) at every valid output voxel of a few frames, with the model in train mode as
the trainer runs it, and per parameter group |grad| / |param| (the relative step a
plain gradient step would take), plus the share of the loss gradient (|dL/dlogits|)
that falls on the voxels the Gaussians reach.

    .venv-ref/bin/python tools/train/probe_gradients.py --weights assets/model/small.safetensors \
        --data out/synth_val --depth out/stereo_val --frames 2
"""
from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torch  # noqa: E402

import datasets as D  # noqa: E402
import evaluate as E  # noqa: E402
import losses as L  # noqa: E402
import train as T  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--depth", default=None)
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    model, cfg = E.load_model(args.weights)
    model.train()
    ds = D.SSCDataset(cfg, args.data, D.DatasetRoot(args.data).available(), args.depth)
    groups = sorted({n.split(".")[0] for n, _ in model.named_parameters()})
    rel = {g: [] for g in groups}
    reached_share = []
    for fi in range(min(args.frames, len(ds))):
        images, mats, points, gt, _ = ds[fi]
        gt = gt.reshape(-1)
        idx = (gt != 255).nonzero().squeeze(1)
        model.zero_grad()
        v_vox, v_gs, a_vox, a_gs, _ = T.TrainForward(model)(images, mats, points, idx,
                                                            full_grid=True)
        logits = v_vox + v_gs
        logits.retain_grad()
        tgt = gt[idx].long()
        probs = torch.softmax(logits, dim=1)
        loss = (L.ce_loss(logits, tgt) + L.lovasz_softmax(probs, tgt)
                + L.sem_scal_loss(probs, tgt) + L.geo_scal_loss(probs, tgt)
                + L.orth_loss(model.ssh.expand.weight) + L.align_loss(a_vox, a_gs))
        loss.backward()
        g = logits.grad.abs().sum(1)
        reached = v_gs.detach().abs().sum(1) > 1e-6
        reached_share.append([float(reached.float().mean()), float(g[reached].sum() / g.sum())])
        for name in groups:
            ps = [p for n, p in model.named_parameters() if n.split(".")[0] == name]
            gn = torch.sqrt(sum((p.grad ** 2).sum() for p in ps if p.grad is not None))
            pn = torch.sqrt(sum((p.detach() ** 2).sum() for p in ps))
            rel[name].append(float(gn / pn.clamp(min=1e-12)))
    res = {
        "weights": args.weights, "frames": len(reached_share),
        "grad_over_param": {k: sum(v) / len(v) for k, v in rel.items()},
        "voxels_reached": sum(r[0] for r in reached_share) / len(reached_share),
        "loss_gradient_on_reached_voxels": sum(r[1] for r in reached_share) / len(reached_share),
    }
    for k, v in res["grad_over_param"].items():
        print(f"  {k:<6} |grad| / |param| {v:.3e}")
    print(f"voxels the Gaussians reach {100 * res['voxels_reached']:.2f} %, "
          f"holding {100 * res['loss_gradient_on_reached_voxels']:.2f} % of |dL/dlogits|")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
