"""The committed tiny fixtures: loadable, consistent with the reference, reproducible."""
import os
import subprocess
import sys

import pytest
import torch

from sphere_ref import SPHERE, kitti, st
from sphere_ref.config import REPO_ROOT, config_from_dict

FIX = os.path.join(REPO_ROOT, "tests", "fixtures", "tiny")
HERE = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))

pytestmark = pytest.mark.skipif(not os.path.exists(os.path.join(FIX, "stages.safetensors")),
                                reason="fixtures not generated")


def load_model(similarity=None):
    import json
    w, meta = st.load(os.path.join(FIX, "weights.safetensors"))
    cfg = config_from_dict(json.loads(meta["sphere.config"]))
    if similarity:
        cfg = cfg.replace(similarity=similarity)
    m = SPHERE(cfg)
    m.load_state_dict(w, strict=True)
    return m.eval(), cfg


def test_library_reads_our_files():
    safetensors = pytest.importorskip("safetensors.torch")
    for f in ("weights", "stages", "stages_dot"):
        a = safetensors.load_file(os.path.join(FIX, f + ".safetensors"))
        b, _ = st.load(os.path.join(FIX, f + ".safetensors"))
        assert sorted(a) == sorted(b)
        for k in a:
            assert torch.equal(a[k], b[k])


@pytest.mark.parametrize("similarity,fname", [("cosine", "stages"), ("dot", "stages_dot")])
def test_stages_recomputed_from_files(similarity, fname):
    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False
    m, cfg = load_model(similarity)
    images, mats, points = kitti.load_frame(cfg, os.path.join(FIX, "sequence"), 1)
    with torch.no_grad():
        out = m(images, mats, points)
    ref, meta = st.load(os.path.join(FIX, fname + ".safetensors"))
    assert meta["sphere.current_frame"] == "1"
    for k, v in ref.items():
        o = out[k].to(v.dtype)
        assert o.shape == v.shape, k
        if v.dtype == torch.float32:
            tol = 1e-4 + 1e-3 * v.abs().max().item()  # SPEC section 9
            assert (o - v).abs().max().item() <= tol, k
        else:
            assert torch.equal(o, v), k


def test_regeneration_is_byte_identical():
    r = subprocess.run([sys.executable, os.path.join(HERE, "make_goldens.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
