"""The trainer: its forward against the reference, its losses, DistributedDataParallel,
resume, the backbone import, the export, and bad input.

    .venv-ref/bin/python -m pytest -q tools/train/tests
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from conftest import ROOT, TRAIN

import datasets as D  # noqa: E402
import forward as fw  # noqa: E402
import train as T  # noqa: E402
from sphere_ref import kitti, st  # noqa: E402
from sphere_ref.config import load_config  # noqa: E402
from sphere_ref.init import init_parameters  # noqa: E402
from sphere_ref.model import SPHERE  # noqa: E402

PY = sys.executable
TRAIN_PY = os.path.join(TRAIN, "train.py")
TORCHRUN = os.path.join(os.path.dirname(PY), "torchrun")


def tiny_model(seed=3):
    cfg = load_config("tiny")
    m = SPHERE(cfg)
    init_parameters(m, seed=seed, ssh_gain=3.0)
    return cfg, m


def run_train(tree, out, *extra, torchrun=False, wait=True):
    args = ["--config", "tiny", "--data", tree, "--depth", os.path.join(tree, "pseudo"),
            "--sequences", "00", "--val-sequences", "none", "--out", out, "--workers", "0",
            "--threads", "1", "--deterministic", "--warmup", "2", "--lr", "1e-3", *extra]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    if torchrun:
        cmd = [TORCHRUN, "--standalone", "--nproc_per_node=2", TRAIN_PY, *args]
    else:
        cmd = [PY, TRAIN_PY, *args]
    if not wait:
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout + p.stderr


def weights(out):
    return st.load(os.path.join(out, "model.safetensors"))[0]


def test_the_dataset_reads_frames_as_the_reference_loader(tree):
    cfg = load_config("tiny")
    ds = D.SSCDataset(cfg, tree, ["0"], "none")
    images, mats, points, gt, key = ds[ds.items.index(("00", 3))]
    ref_images, ref_mats, _ = kitti.load_frame(cfg, os.path.join(tree, "sequences", "00"), 3)
    assert key == ("00", 3)
    assert len(images) == len(cfg.frames) == 2 and all(im is not None for im in images)
    for a, b in zip(images, ref_images):
        assert torch.equal(a, b)
    for a, b in zip(mats, ref_mats):
        np.testing.assert_array_equal(a, b)
    assert points is None
    assert gt.shape == tuple(cfg.output_grid) and gt.dtype == torch.uint8
    # Frame 0: its offset -1 falls before the sequence start and is skipped.
    images, mats, _, _, _ = ds[ds.items.index(("00", 0))]
    assert images[1] is None and mats[1] is None


def test_training_forward_lifts_every_frame_and_equals_the_full_forward(tree):
    cfg, model = tiny_model()
    model.eval()
    ds = D.SSCDataset(cfg, tree, ["00"], os.path.join(tree, "pseudo"))
    images, mats, points, _, _ = ds[ds.items.index(("00", 4))]
    with torch.no_grad():
        ref = model(images, mats, points)
        t = fw.trunk(model, images, mats, points)
        v_vox = fw.head_full(model, t["f_fused"])
        v_gs = fw.splat_full(cfg, t)
    assert int(t["lift_count"].max()) == 2, "both frames of the 2-frame config are lifted"
    assert torch.equal(t["lift_count"], ref["lift_count"])
    assert torch.equal(t["f_lift"], ref["F_lift"])
    assert torch.equal(t["f_fused"], ref["F_fused"])
    assert torch.equal(t["p_anc"], ref["P_anc"])
    torch.testing.assert_close(v_vox, ref["V_voxel"], atol=1e-6, rtol=0)
    torch.testing.assert_close(v_gs, ref["V_gauss"], atol=1e-6, rtol=0)


def test_full_grid_loss_equals_sampled_loss_when_samples_cover_every_voxel(tree):
    cfg, model = tiny_model()
    model.train()
    ds = D.SSCDataset(cfg, tree, ["00"], os.path.join(tree, "pseudo"))
    images, mats, points, gt, _ = ds[2]
    gt = gt.reshape(-1)
    idx = (gt != 255).nonzero().squeeze(1)
    step = T.TrainForward(model)
    torch.manual_seed(0)
    full = step(images, mats, points, idx, full_grid=True)
    torch.manual_seed(0)
    sampled = step(images, mats, points, idx, full_grid=False)
    for a, b in zip(full, sampled):
        torch.testing.assert_close(a, b, atol=2e-6, rtol=1e-5)
    tgt = gt[idx].long()

    def loss(v):
        logits = v[0] + v[1]
        p = torch.softmax(logits, 1)
        return torch.stack([T.L.ce_loss(logits, tgt), T.L.lovasz_softmax(p, tgt),
                            T.L.sem_scal_loss(p, tgt), T.L.geo_scal_loss(p, tgt),
                            T.L.align_loss(v[2], v[3])])

    torch.testing.assert_close(loss(full), loss(sampled), atol=1e-6, rtol=1e-5)


def test_orth_loss_is_the_sum_of_absolute_entries():
    w = torch.tensor([[1.0, 2.0], [0.0, 1.0], [3.0, -1.0]])
    g = w @ w.t() - torch.eye(3)
    assert T.L.orth_loss(w, lam=1.0).item() == pytest.approx(g.abs().sum().item())


def test_two_processes_under_torchrun_equal_one_process_with_the_same_batch(tree, tmp_path):
    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    common = ("--iters", "3", "--batch", "2", "--loss-samples", "3000")
    run_train(tree, one, *common)
    text = run_train(tree, two, *common, torchrun=True)
    assert "2 process(es) x 1 accumulated = batch 2" in text, text
    a, b = weights(one), weights(two)
    assert a.keys() == b.keys()
    worst = 0.0
    for k in a:
        if "running_" in k:  # BatchNorm statistics are per process (rank 0's are kept)
            continue
        worst = max(worst, (a[k] - b[k]).abs().max().item())
    assert worst <= 1e-6, f"parameters differ by {worst}"


def test_kill_and_resume_gives_the_same_weights(tree, tmp_path):
    full, killed = str(tmp_path / "full"), str(tmp_path / "killed")
    common = ("--iters", "5", "--batch", "1", "--loss-samples", "3000", "--ckpt-every", "1")
    run_train(tree, full, *common)
    p = run_train(tree, killed, *common, wait=False)
    ckpt = os.path.join(killed, "ckpt.pt")
    t0 = time.time()
    while True:
        if os.path.exists(ckpt):
            try:
                if torch.load(ckpt, weights_only=False)["step"] >= 2:
                    break
            except Exception:  # a checkpoint being renamed into place
                pass
        assert p.poll() is None, "the run ended before it could be killed"
        assert time.time() - t0 < 300
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    step = torch.load(ckpt, weights_only=False)["step"]
    assert 2 <= step < 5, f"killed at step {step}"
    assert not os.path.exists(os.path.join(killed, "model.safetensors"))
    text = run_train(tree, killed, *common, "--resume")
    assert f"resumed at step {step}" in text
    a, b = weights(full), weights(killed)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows = open(os.path.join(killed, "log.csv")).read().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3", "4", "5"]


def test_backbone_import_matches_torchvisions_layer3_features(tmp_path):
    import torchvision
    import backbone
    torch.manual_seed(5)
    ref = torchvision.models.resnet50(weights=None)
    # Non-trivial BatchNorm statistics, as a trained backbone has.
    for m in ref.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    path = str(tmp_path / "resnet50.pth")
    torch.save(ref.state_dict(), path)
    cfg = load_config("full")
    model = SPHERE(cfg)
    assert backbone.load_backbone(model, path) == len(
        [k for k in model.image.state_dict() if not k.startswith("fpn.")])
    ref.eval()
    model.eval()
    x = torch.randn(1, 3, 96, 160)
    with torch.no_grad():
        want = ref.layer3(ref.layer2(ref.layer1(ref.maxpool(ref.relu(ref.bn1(ref.conv1(x)))))))
        im = model.image
        got = im.layer3(im.layer2(im.layer1(im.stem(x))))
    err = (got - want).abs().max().item()
    assert err <= 1e-5 * max(1.0, want.abs().max().item()), err
    # A backbone that does not fit is named.
    with pytest.raises(backbone.BackboneError, match="mis-shaped: conv1.weight"):
        backbone.load_backbone(SPHERE(load_config("small")), path)
    torch.save({k: v for k, v in ref.state_dict().items() if k != "layer2.0.conv2.weight"}, path)
    with pytest.raises(backbone.BackboneError, match="missing: layer2.0.conv2.weight"):
        backbone.load_backbone(SPHERE(cfg), path)


def test_exported_weights_give_the_references_labels_in_the_engine(tree, tmp_path):
    binary = os.path.join(ROOT, "target", "release", "sphere")
    if not os.path.exists(binary):
        pytest.fail(f"{binary} is missing: cargo build --release (tools/check_reference.sh does)")
    out = str(tmp_path / "train")
    run_train(tree, out, "--iters", "2", "--batch", "1", "--loss-samples", "3000")
    w, meta = st.load(os.path.join(out, "model.safetensors"))
    assert json.loads(meta["sphere.config"])["name"] == "tiny"
    pred = str(tmp_path / "pred")
    p = subprocess.run([binary, "complete", "--data", tree, "--sequences", "00", "--out", pred,
                        "--weights", os.path.join(out, "model.safetensors"), "--depth",
                        os.path.join(tree, "pseudo"), "--backend", "cpu"],
                       capture_output=True, text=True, env=dict(os.environ, RUST_BACKTRACE="0"))
    assert p.returncode == 0, p.stdout + p.stderr
    cfg = load_config("tiny")
    model = SPHERE(cfg)
    model.load_state_dict(w)
    model.eval()
    ds = D.SSCDataset(cfg, tree, ["00"], os.path.join(tree, "pseudo"))
    inv = D.learning_map_inv()
    to_raw = np.array([inv[c] for c in range(cfg.classes)], dtype=np.uint16)
    for i, (seq, fr) in enumerate(ds.items):
        images, mats, points, _, _ = ds[i]
        with torch.no_grad():
            labels = model(images, mats, points)["labels"].numpy()
        up = labels.repeat(4, 0).repeat(4, 1).repeat(4, 2)  # nearest, to 256 x 256 x 32
        got = np.fromfile(os.path.join(pred, "sequences", seq, "predictions", f"{fr:06d}.label"),
                          dtype=np.uint16).reshape(256, 256, 32)
        share = (got == to_raw[up]).mean()
        assert share >= 0.9999, f"{seq}/{fr}: {share:.6f} of the labels equal"


def test_bad_input_is_named(tree, tmp_path):
    cfg = load_config("tiny")
    with pytest.raises(D.DataError, match="neither layout"):
        D.SSCDataset(cfg, str(tmp_path), ["00"], "none")
    with pytest.raises(D.DataError, match="no frames with voxel ground truth in sequences 08"):
        os.makedirs(os.path.join(tree, "sequences", "08", "image_2"), exist_ok=True)
        D.SSCDataset(cfg, tree, ["08"], "none")
    with pytest.raises(D.DataError, match="camera-only by default"):
        D.SSCDataset(cfg, tree, ["00"], None)
    with pytest.raises(D.DataError, match="no such sequence"):
        D.SSCDataset(cfg, tree, ["5"], "none")
    with pytest.raises(D.DataError, match="predicts 20 classes, but kitti360 has 19"):
        D.SSCDataset(cfg, tree, ["00"], "none", dataset="kitti360")
    # A checkpoint of another config.
    out = str(tmp_path / "o")
    run_train(tree, out, "--iters", "1", "--batch", "1", "--loss-samples", "2000")
    ck = torch.load(os.path.join(out, "ckpt.pt"), weights_only=False)
    ck["config"]["channels"] = 32
    torch.save(ck, os.path.join(out, "ckpt.pt"))
    p = subprocess.run([PY, TRAIN_PY, "--config", "tiny", "--data", tree, "--depth", "none",
                        "--sequences", "00", "--val-sequences", "none", "--out", out,
                        "--resume", "--workers", "0"], capture_output=True, text=True)
    assert p.returncode != 0
    assert "a checkpoint of config tiny, not tiny (differs in channels)" in p.stderr, p.stderr


def test_self_distillation_keeps_an_ema_teacher(tree, tmp_path):
    out = str(tmp_path / "sd")
    text = run_train(tree, out, "--iters", "2", "--batch", "1", "--loss-samples", "3000",
                     "--self-distill", "--ema-decay", "0.5")
    ck = torch.load(os.path.join(out, "ckpt.pt"), weights_only=False)
    student, teacher = ck["model"], ck["teacher"]
    assert teacher is not None and teacher.keys() == student.keys()
    rows = open(os.path.join(out, "log.csv")).read().splitlines()
    header = rows[0].split(",")
    distill = [float(r.split(",")[header.index("distill")]) for r in rows[1:]]
    assert distill[0] == 0.0 and distill[1] > 0.0, distill  # same weights at step 1
    # After 2 steps with decay 0.5 the teacher sits between the initial and the final
    # weights: it differs from the student where the student moved.
    moved = [k for k in student if "running" not in k
             and not torch.equal(student[k], teacher[k])]
    assert len(moved) > len(student) // 2, text


def test_anchor_guidance_ranks_occupied_feature_voxels_first(tree):
    # feature_occupancy: a feature voxel is occupied when any of its u^3 output voxels
    # holds a class 1..N-1; empty (0) and ignored (255) voxels are not.
    cfg = load_config("tiny")
    X, Y, Z = cfg.feature_grid
    u = cfg.upsample
    gt = torch.zeros(X * u, Y * u, Z * u, dtype=torch.uint8)
    gt[0, 0, 0] = 3                      # feature voxel (0, 0, 0): occupied
    gt[u:2 * u, 0:u, 0:u] = 255          # feature voxel (1, 0, 0): all ignored
    gt[2 * u, 0, 0] = 255                # feature voxel (2, 0, 0): partly ignored, empty
    gt[3 * u, 0, 0] = 255
    gt[3 * u, 0, 1] = 9                  # feature voxel (3, 0, 0): ignored and occupied
    occ = T.feature_occupancy(gt.reshape(-1), cfg)
    flat = lambda x, y, z: (x * Y + y) * Z + z  # noqa: E731
    assert occ[flat(0, 0, 0)] == 1 and occ[flat(3, 0, 0)] == 1
    assert occ[flat(1, 0, 0)] == 0 and occ[flat(2, 0, 0)] == 0
    assert occ.sum() == 2 and occ.numel() == X * Y * Z

    # The loss falls as the occupied voxels move up the ranking, and its gradient pushes
    # their scores up and the others down.
    g = torch.Generator().manual_seed(0)
    occupied = (torch.rand(X * Y * Z, generator=g) < 0.1).float()
    noise = torch.randn(X * Y * Z, generator=g)
    good = T.L.anchor_guidance_loss(noise + 3 * occupied, occupied)
    bad = T.L.anchor_guidance_loss(noise - 3 * occupied, occupied)
    assert good.item() < 0.25 * bad.item(), (good, bad)
    s = noise.clone().requires_grad_(True)
    T.L.anchor_guidance_loss(s, occupied).backward()
    assert (s.grad[occupied == 1] < 0).float().mean() > 0.95
    assert (s.grad[occupied == 0] > 0).float().mean() > 0.95
