"""Checks forward.py (sampled head and splatting) against sphere_ref's full forward."""
import os, sys
HERE = os.path.dirname(os.path.abspath(__file__)); sys.path.insert(0, HERE)
import torch
import data, forward as fw
from sphere_ref.config import load_config
from sphere_ref.init import init_parameters
from sphere_ref.model import SPHERE

torch.set_num_threads(1)
cfg = load_config(sys.argv[2] if len(sys.argv) > 2 else "small")
frames = data.list_frames(sys.argv[1])
cache = data.FrameCache(cfg, data.completion_lut())
model = SPHERE(cfg); init_parameters(model, seed=0, ssh_gain=3.0); model.eval()
images, mats, pts, gt = cache.get(*frames[0])
with torch.no_grad():
    ref = model(images, mats, pts)
    t = fw.trunk(model, images, mats, pts)
    assert torch.equal(t["p_anc"], ref["P_anc"])
    anc = fw.anchor_output_voxels(cfg, t["p_anc"])
    idx = torch.unique(torch.cat([torch.randint(0, gt.numel(), (50000,)), anc]))
    vv = fw.head_at(model, t["f_fused"], idx)
    vg = fw.splat_at(cfg, t, idx)
    rv = ref["V_voxel"].reshape(cfg.classes, -1)[:, idx].t()
    rg = ref["V_gauss"].reshape(cfg.classes, -1)[:, idx].t()
    print("head max abs diff", (vv - rv).abs().max().item(), "scale", rv.abs().max().item())
    print("splat max abs diff", (vg - rg).abs().max().item(), "scale", rg.abs().max().item(),
          "nonzero", (rg != 0).sum().item())
    # anchor voxels' centres inside the anchor's feature voxel
    X, Y, Z = cfg.feature_grid; u = cfg.upsample
    a, b, c = fw.out_coords(anc, cfg.output_grid)
    k = torch.arange(cfg.anchors).repeat_interleave(u ** 3)
    p = t["p_anc"][k]
    assert torch.equal(a // u, p // (Y * Z)) and torch.equal(b // u, (p // Z) % Y) and torch.equal(c // u, p % Z)
    print("ok")
