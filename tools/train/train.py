"""Train SPHERE (the reference model of tools/reference) as the paper does (SPEC 4.6).

One process (CPU, or one GPU):
    .venv-ref/bin/python tools/train/train.py --config full --data /data/semantickitti \\
        --depth /data/semantickitti/sequences_msnet3d_lidar --out out/full \\
        --backbone-init resnet50-11ad3fa6.pth --amp bf16 --checkpoint-activations
N GPUs on one node (PyTorch's DistributedDataParallel, NCCL; gloo on CPU):
    torchrun --nproc_per_node=4 tools/train/train.py --config full ...
Several nodes: `srun torchrun ...` (tools/train/README.md has a Slurm script).

Defaults are the paper's recipe: AdamW lr 2e-4, weight decay 1e-2, total batch 4 (one
frame per process and step, gradient accumulation for the rest), 24 epochs, a linear
warm-up then cosine decay, every temporal frame of the config lifted as in inference,
losses at every valid output voxel (`--loss-samples N` draws N voxels instead: an
explicit option for CPU runs), depth camera-only (`--depth DIR`, a pseudo-LiDAR folder;
`velodyne` only when asked). Checkpoints (rank 0) every --ckpt-every steps and at each
epoch end, `--resume` continues bit for bit on CPU; validation with the official metrics
after each epoch; at the end `OUT/model.safetensors` with its `sphere.config`, which
`sphere complete --weights` runs as it is.
"""
from __future__ import annotations

import argparse
import copy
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
import torch.distributed as dist  # noqa: E402
import torch.nn as nn  # noqa: E402

import datasets as D  # noqa: E402  (puts tools/reference on sys.path)
import forward as fw  # noqa: E402
import losses as L  # noqa: E402
from sphere_ref import st  # noqa: E402
from sphere_ref.config import load_config  # noqa: E402
from sphere_ref.init import init_parameters  # noqa: E402
from sphere_ref.model import BN, SPHERE  # noqa: E402

COLS = ["step", "epoch", "time_s", "lr", "loss", "ce", "lovasz", "scal_sem", "scal_geo",
        "orth", "align", "distill", "guidance", "sc_iou", "miou", "voxels"]


class ConfigMismatch(Exception):
    pass


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="full", help="full, full-kitti360, small, tiny or a JSON file")
    ap.add_argument("--data", required=True, help="dataset root, SemanticKITTI or SSCBench-KITTI-360 layout")
    ap.add_argument("--dataset", choices=["semantickitti", "kitti360"], default=None,
                    help="label map (default: the root's layout's)")
    ap.add_argument("--sequences", default=None,
                    help="training sequences, comma-separated (default: the official train split)")
    ap.add_argument("--val-sequences", default=None,
                    help="validation sequences (default: the official val split; 'none' to skip)")
    ap.add_argument("--depth", default=None,
                    help="DIR (pseudo-LiDAR folder), velodyne (the scan: LiDAR-assisted) or none")
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=24)
    ap.add_argument("--iters", type=int, default=None, help="stop after this many steps (a short run)")
    ap.add_argument("--batch", type=int, default=4, help="total batch: frames per optimiser step")
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--lr-min", type=float, default=2e-6)
    ap.add_argument("--warmup", type=int, default=500, help="linear warm-up steps")
    ap.add_argument("--wd", type=float, default=1e-2)
    ap.add_argument("--loss-samples", type=int, default=0,
                    help="losses at N random valid voxels (+ the anchors') instead of all (CPU runs)")
    ap.add_argument("--no-class-weights", action="store_true")
    ap.add_argument("--amp", choices=["off", "bf16", "fp16"], default="off")
    ap.add_argument("--checkpoint-activations", action="store_true",
                    help="recompute the image encoder's and voxel branch's activations in backward")
    ap.add_argument("--self-distill", action="store_true",
                    help="an EMA teacher's softened predictions supervise the student (KL)")
    ap.add_argument("--ema-decay", type=float, default=0.999)
    ap.add_argument("--distill-weight", type=float, default=1.0)
    ap.add_argument("--distill-temperature", type=float, default=1.0)
    ap.add_argument("--anchor-guidance", type=float, default=0.0,
                    help="weight of a loss that ranks M_sim higher at occupied feature voxels "
                         "(0: off, SPEC 4.6's loss only)")
    ap.add_argument("--align-weight", type=float, default=1.0,
                    help="weight of L_align (SPEC 4.6: 1; 0 turns it off, an ablation)")
    ap.add_argument("--align-to-voxel", action="store_true",
                    help="L_align with V_voxel detached: it pulls V_gauss towards V_voxel and "
                         "passes no gradient through V_voxel (an ablation)")
    ap.add_argument("--no-gaussians", action="store_true",
                    help="train V_voxel alone (the Gaussian branch's logits and L_align off): "
                         "the ablation baseline the paper compares against")
    ap.add_argument("--backbone-init", default=None,
                    help="torchvision resnet50 state_dict (.pth) for image.*")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="DataLoader worker processes")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--ckpt-every", type=int, default=500)
    ap.add_argument("--val-frames", type=int, default=0, help="validate on the first N frames (0: all)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--deterministic", action="store_true",
                    help="torch.use_deterministic_algorithms (bit-identical resume on CPU)")
    return ap.parse_args(argv)


def lr_at(step, total, args):
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    p = min(1.0, (step - args.warmup) / max(1, total - args.warmup))
    return args.lr_min + 0.5 * (args.lr - args.lr_min) * (1 + math.cos(math.pi * p))


class TrainForward(nn.Module):
    """The training forward as one module, so DistributedDataParallel sees it: V_voxel
    and V_gauss at the loss voxels (all valid ones, or `idx`) and at the anchors' output
    voxels."""

    def __init__(self, model, checkpoint=False, gaussians=True):
        super().__init__()
        self.model = model
        self.checkpoint = checkpoint
        self.gaussians = gaussians

    def forward(self, images, mats, points, loss_idx, full_grid: bool):
        cfg = self.model.cfg
        t = fw.trunk(self.model, images, mats, points, checkpoint=self.checkpoint)
        anc = fw.anchor_output_voxels(cfg, t["p_anc"])
        if full_grid:
            n = cfg.classes
            v_vox = fw.head_full(self.model, t["f_fused"]).reshape(n, -1).t()
            v_gs = (fw.splat_full(cfg, t).reshape(n, -1).t() if self.gaussians
                    else torch.zeros_like(v_vox))
            return (v_vox[loss_idx], v_gs[loss_idx], v_vox[anc], v_gs[anc], t["m_sim"])
        U, inv = torch.unique(torch.cat([loss_idx, anc]), return_inverse=True)
        pos_s, pos_a = inv[:loss_idx.numel()], inv[loss_idx.numel():]
        v_vox = fw.head_at(self.model, t["f_fused"], U)
        v_gs = fw.splat_at(cfg, t, U) if self.gaussians else torch.zeros_like(v_vox)
        return (v_vox[pos_s], v_gs[pos_s], v_vox[pos_a], v_gs[pos_a], t["m_sim"])


def feature_occupancy(gt, cfg):
    """The ground truth at the feature grid: occupied [V] float, a feature voxel occupied
    when any of its u^3 output voxels holds a class 1..N-1. Ignored (255) voxels count as
    not occupied: anchors there cannot reach a loss, so the ranking puts them below."""
    X, Y, Z = cfg.feature_grid
    u = cfg.upsample
    b = gt.reshape(X, u, Y, u, Z, u).permute(0, 2, 4, 1, 3, 5).reshape(X * Y * Z, -1)
    return ((b > 0) & (b < 255)).any(dim=1).float()


def class_weights(ds, n):
    counts = np.zeros(n, dtype=np.int64)
    for seq, fr in ds.items:
        gt = ds.ground_truth(ds.seqs[seq], fr).reshape(-1)
        counts += np.bincount(gt[gt != 255], minlength=256)[:n]
    return counts, 1.0 / np.log(np.maximum(counts, 1) + 1.001)  # MonoScene's 1 / log(f + 1e-3)


def confusion(pred, gt, n):
    m = gt != 255
    return np.bincount(gt[m].astype(np.int64) * n + pred[m].astype(np.int64),
                       minlength=n * n).reshape(n, n)


def metrics(cm):
    """SPEC section 7 (the official evaluator's formulas)."""
    tp = np.diag(cm).astype(np.float64)
    iou = tp / (cm.sum(0) + cm.sum(1) - tp + 1e-15)
    occ_tp, occ_fp, occ_fn = cm[1:, 1:].sum(), cm[0, 1:].sum(), cm[1:, 0].sum()
    return {"sc_iou": float(occ_tp / (occ_tp + occ_fp + occ_fn + 1e-15)),
            "sc_precision": float(occ_tp / (occ_tp + occ_fp + 1e-15)),
            "sc_recall": float(occ_tp / (occ_tp + occ_fn + 1e-15)),
            "miou": float(iou[1:].mean()), "iou": iou[1:].tolist()}


def validate(model, ds, device, limit=0):
    """The reference's full forward in eval mode over the validation frames."""
    n = model.cfg.classes
    cm = np.zeros((n, n), np.int64)
    was = model.training
    model.eval()
    items = range(len(ds)) if not limit else range(min(limit, len(ds)))
    with torch.no_grad():
        for i in items:
            images, mats, points, gt, _ = ds[i]
            images = [None if im is None else im.to(device) for im in images]
            points = None if points is None else points.to(device)
            out = model(images, mats, points)
            cm += confusion(out["labels"].cpu().numpy().reshape(-1), gt.numpy().reshape(-1), n)
    model.train(was)
    return metrics(cm), len(items)


def export(model, cfg, path):
    """SPEC section 5 safetensors with `sphere.config`, atomically."""
    sd = {k: v.detach().float().cpu().contiguous() for k, v in model.state_dict().items()}
    for k, v in sd.items():
        if not torch.isfinite(v).all():
            raise RuntimeError(f"{k} is not finite: refusing to export")
    tmp = path + ".tmp"
    st.save(sd, tmp, {"sphere.config": cfg.to_json(), "sphere.format": "1"})
    os.replace(tmp, path)


class Run:
    """Distributed context: rank, world, device."""

    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local = int(os.environ.get("LOCAL_RANK", "0"))
        self.cuda = torch.cuda.is_available()
        if self.world > 1:
            dist.init_process_group("nccl" if self.cuda else "gloo")
        self.device = torch.device(f"cuda:{self.local}" if self.cuda else "cpu")
        if self.cuda:
            torch.cuda.set_device(self.device)

    @property
    def main(self):
        return self.rank == 0

    def barrier(self):
        if self.world > 1:
            dist.barrier()

    def close(self):
        if self.world > 1:
            dist.destroy_process_group()


def to_device(sample, device):
    images, mats, points, gt, key = sample
    images = [None if im is None else im.to(device) for im in images]
    points = None if points is None else points.to(device)
    return images, mats, points, gt, key


def main(argv=None):
    args = parse(argv)
    run = Run()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.deterministic:
        torch.use_deterministic_algorithms(True)
    torch.manual_seed(args.seed)
    cfg = load_config(args.config)
    N = cfg.classes
    os.makedirs(args.out, exist_ok=True)

    def log(msg):
        if run.main:
            print(msg, flush=True)

    # Data.
    root = D.DatasetRoot(args.data, args.dataset)
    train_names = (args.sequences.split(",") if args.sequences
                   else D.split_sequences(root.dataset, "train"))
    train = D.SSCDataset(cfg, args.data, train_names, args.depth, args.dataset)
    val = None
    if args.val_sequences != "none":
        names = (args.val_sequences.split(",") if args.val_sequences
                 else D.split_sequences(root.dataset, "val"))
        try:
            val = D.SSCDataset(cfg, args.data, names, args.depth, args.dataset)
        except D.DataError as e:
            if args.val_sequences:
                raise
            log(f"no validation: {e}")
    if args.batch % run.world:
        raise SystemExit(f"--batch {args.batch} is not a multiple of the {run.world} processes")
    accum = args.batch // run.world
    sampler = torch.utils.data.distributed.DistributedSampler(
        train, num_replicas=run.world, rank=run.rank, shuffle=True, seed=args.seed, drop_last=True)
    steps_per_epoch = len(sampler) // accum
    if steps_per_epoch == 0:
        raise SystemExit(f"{len(train)} training frames are fewer than one batch of {args.batch}")
    total = args.epochs * steps_per_epoch
    if args.iters is not None:
        total = min(total, args.iters)
    log(f"{len(train)} training frames ({', '.join(train.seqs)}), depth {train.depth.label()}, "
        f"{run.world} process(es) x {accum} accumulated = batch {args.batch}, "
        f"{steps_per_epoch} steps an epoch, {total} steps"
        + (f"; {len(val)} validation frames" if val else ""))

    # Model.
    model = SPHERE(cfg)
    init_parameters(model, seed=args.seed, ssh_gain=1.0)
    for m in model.modules():
        if isinstance(m, BN):
            m.momentum = 0.1
    if args.backbone_init:
        import backbone
        n = backbone.load_backbone(model, args.backbone_init)
        log(f"image encoder: {n} tensors from {args.backbone_init}")
    model.to(run.device)
    model.train()
    teacher = None
    if args.self_distill:
        teacher = copy.deepcopy(model)
        teacher.requires_grad_(False)
    step_module = TrainForward(model, args.checkpoint_activations,
                               gaussians=not args.no_gaussians)
    if run.world > 1:
        step_module = nn.parallel.DistributedDataParallel(
            step_module, device_ids=[run.local] if run.cuda else None)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.wd)
    scaler = torch.amp.GradScaler("cuda") if (args.amp == "fp16" and run.cuda) else None
    amp_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(args.amp)

    ckpt_path = os.path.join(args.out, "ckpt.pt")
    step = 0
    cw = None
    if args.resume and os.path.exists(ckpt_path):
        ck = torch.load(ckpt_path, map_location=run.device, weights_only=False)
        if ck["config"] != cfg.to_dict():
            differ = sorted(k for k in cfg.to_dict() if ck["config"].get(k) != cfg.to_dict()[k])
            raise ConfigMismatch(f"{ckpt_path}: a checkpoint of config {ck['config'].get('name')}, "
                                 f"not {cfg.name} (differs in {', '.join(differ)})")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        if teacher is not None and ck.get("teacher") is not None:
            teacher.load_state_dict(ck["teacher"])
        step = ck["step"]
        cw = ck.get("class_weights")
        log(f"resumed at step {step} from {ckpt_path}")
    if cw is None and not args.no_class_weights:
        counts, w = class_weights(train, N)
        cw = w.tolist()
        if run.main:
            with open(os.path.join(args.out, "class_weights.json"), "w") as f:
                json.dump({"frames": len(train), "counts": counts.tolist(), "weights": cw}, f, indent=1)
    weights = None if args.no_class_weights else torch.tensor(cw, dtype=torch.float32, device=run.device)

    def save(epoch_done):
        if not run.main:
            return
        tmp = ckpt_path + ".tmp"
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                    "teacher": None if teacher is None else teacher.state_dict(),
                    "step": step, "epoch_done": epoch_done, "config": cfg.to_dict(),
                    "class_weights": cw, "args": vars(args)}, tmp)
        os.replace(tmp, ckpt_path)

    log_path = os.path.join(args.out, "log.csv")
    logf = None
    if run.main:
        fresh = not (args.resume and os.path.exists(log_path) and step > 0)
        if not fresh:  # drop rows past the checkpoint (a killed run may have logged more)
            with open(log_path) as f:
                rows = [r for r in csv.reader(f)]
            rows = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= step]
            with open(log_path, "w", newline="") as f:
                csv.writer(f).writerows(rows)
        logf = open(log_path, "w" if fresh else "a", newline="")
        if fresh:
            csv.writer(logf).writerow(COLS)
    t_start = time.time()

    while step < total:
        epoch = step // steps_per_epoch
        sampler.set_epoch(epoch)
        order = list(sampler)
        done_in_epoch = step - epoch * steps_per_epoch
        todo = order[done_in_epoch * accum: steps_per_epoch * accum]
        loader = torch.utils.data.DataLoader(
            torch.utils.data.Subset(train, todo), batch_size=1, shuffle=False,
            num_workers=args.workers, collate_fn=D.collate_one,
            persistent_workers=False)
        it = iter(loader)
        for _ in range(done_in_epoch, steps_per_epoch):
            lr = lr_at(step, total, args)
            for pg in opt.param_groups:
                pg["lr"] = lr
            parts = {k: 0.0 for k in COLS[4:13]}
            voxels = 0
            cm = np.zeros((N, N), np.int64)
            for micro in range(accum):
                images, mats, points, gt, key = to_device(next(it)[0], run.device)
                gt = gt.reshape(-1).to(run.device)
                valid = (gt != 255).nonzero().squeeze(1)
                if args.loss_samples:
                    g = torch.Generator().manual_seed(
                        (args.seed * 1_000_003 + step) * 1009 + run.rank * accum + micro)
                    pick = torch.randperm(valid.numel(), generator=g)[:args.loss_samples]
                    idx = valid[pick.to(valid.device)]
                else:
                    idx = valid
                sync = micro == accum - 1 or run.world == 1
                ctx = (step_module.no_sync() if (run.world > 1 and not sync)
                       else _null())
                with ctx:
                    with torch.autocast(run.device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
                        v_vox, v_gs, a_vox, a_gs, m_sim = step_module(
                            images, mats, points, idx, full_grid=not args.loss_samples)
                    logits = (v_vox + v_gs).float()
                    tgt = gt[idx].long()
                    probs = torch.softmax(logits, dim=1)
                    terms = {
                        "ce": L.ce_loss(logits, tgt, weights),
                        "lovasz": L.lovasz_softmax(probs, tgt),
                        "scal_sem": L.sem_scal_loss(probs, tgt),
                        "scal_geo": L.geo_scal_loss(probs, tgt),
                        "orth": L.orth_loss(model.ssh.expand.weight),
                    }
                    if not args.no_gaussians and args.align_weight:
                        a_v = a_vox.float()
                        if args.align_to_voxel:
                            a_v = a_v.detach()
                        terms["align"] = args.align_weight * L.align_loss(a_v, a_gs.float())
                    if args.anchor_guidance:
                        terms["guidance"] = args.anchor_guidance * L.anchor_guidance_loss(
                            m_sim.float(), feature_occupancy(gt, cfg))
                    if teacher is not None:
                        with torch.no_grad(), torch.autocast(run.device.type, dtype=amp_dtype,
                                                             enabled=amp_dtype is not None):
                            tv, tg, _, _, _ = TrainForward(teacher)(
                                images, mats, points, idx, full_grid=not args.loss_samples)
                        terms["distill"] = args.distill_weight * L.distill_loss(
                            logits, (tv + tg).float(), args.distill_temperature)
                    loss = sum(terms.values()) / accum
                    if scaler is not None:
                        scaler.scale(loss).backward()
                    else:
                        loss.backward()
                for k, v in terms.items():
                    parts[k] += v.item() / accum
                parts["loss"] += loss.item()
                voxels += idx.numel()
                cm += confusion(logits.argmax(1).cpu().numpy(), tgt.cpu().numpy(), N)
            if scaler is not None:
                scaler.step(opt)
                scaler.update()
            else:
                opt.step()
            opt.zero_grad(set_to_none=True)
            if teacher is not None:
                with torch.no_grad():
                    for pt, ps in zip(teacher.parameters(), model.parameters()):
                        pt.mul_(args.ema_decay).add_(ps.detach(), alpha=1 - args.ema_decay)
                    for bt, bs in zip(teacher.buffers(), model.buffers()):
                        bt.copy_(bs)
            step += 1
            m = metrics(cm)
            if logf is not None:
                csv.writer(logf).writerow(
                    [step, epoch, f"{time.time() - t_start:.1f}", f"{lr:.3e}"]
                    + [f"{parts[k]:.6f}" for k in COLS[4:13]]
                    + [f"{m['sc_iou']:.4f}", f"{m['miou']:.4f}", voxels])
                logf.flush()
            if step % 10 == 0 or step <= 3:
                log(f"step {step}/{total} epoch {epoch} lr {lr:.2e} loss {parts['loss']:.4f} "
                    f"ce {parts['ce']:.4f} lov {parts['lovasz']:.4f} align {parts['align']:.4f} "
                    f"sc {m['sc_iou']:.3f} miou {m['miou']:.3f} "
                    f"({(time.time() - t_start) / max(1, step):.2f} s a step)")
            if step % args.ckpt_every == 0:
                save(False)
            if step >= total:
                break
        epoch_done = step % steps_per_epoch == 0
        if epoch_done or step >= total:
            save(epoch_done)
            if val is not None and run.main:
                res, nf = validate(model, val, run.device, args.val_frames)
                res.update(step=step, epoch=epoch, frames=nf)
                with open(os.path.join(args.out, "val.jsonl"), "a") as f:
                    f.write(json.dumps(res) + "\n")
                log(f"validation after epoch {epoch} ({nf} frames): SC IoU {100 * res['sc_iou']:.2f} "
                    f"mIoU {100 * res['miou']:.2f}")
            run.barrier()
    if run.main:
        export(model, cfg, os.path.join(args.out, "model.safetensors"))
        log(f"done: {step} steps in {time.time() - t_start:.0f} s; "
            f"{os.path.join(args.out, 'model.safetensors')}")
    if logf is not None:
        logf.close()
    run.close()


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


if __name__ == "__main__":
    try:
        main()
    except (D.DataError, ConfigMismatch) as e:
        sys.exit(f"error: {e}")
