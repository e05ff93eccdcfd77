"""Trilinear upsampling, lifting sampler, similarity, top-K, voxel head."""
import numpy as np
import torch
import torch.nn.functional as F

from sphere_ref import geometry, load_config
from sphere_ref.model import similarity, topk_desc, voxel_centres
from sphere_ref.init import build


def trilinear_explicit(x, u):
    """[C, X, Y, Z] -> [C, uX, uY, uZ], align_corners=False, written out:
    source coordinate s = (o + 0.5) / u - 0.5, clamped below at 0; i0 = floor(s),
    i1 = min(i0 + 1, n - 1), weight s - i0."""
    C = x.shape[0]
    out = x.double()
    for axis in (1, 2, 3):
        n = out.shape[axis]
        o = torch.arange(n * u, dtype=torch.float64)
        s = ((o + 0.5) / u - 0.5).clamp(min=0)
        i0 = torch.floor(s).long()
        i1 = (i0 + 1).clamp(max=n - 1)
        l = (s - i0).view([-1 if a == axis else 1 for a in range(4)])
        a = out.index_select(axis, i0)
        b = out.index_select(axis, i1)
        out = a * (1 - l) + b * l
    return out


def test_trilinear_matches_interpolate():
    g = torch.Generator().manual_seed(0)
    for shape, u in (((3, 4, 5, 2), 2), ((2, 3, 3, 4), 4), ((1, 8, 8, 1), 2)):
        x = torch.randn(shape, generator=g)
        ref = F.interpolate(x[None], size=tuple(d * u for d in shape[1:]), mode="trilinear",
                            align_corners=False)[0]
        ref2 = F.interpolate(x[None], scale_factor=u, mode="trilinear", align_corners=False)[0]
        ours = trilinear_explicit(x, u)
        torch.testing.assert_close(ref.double(), ours, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(ref, ref2)


def test_grid_sample_equals_direct_bilinear():
    g = torch.Generator().manual_seed(1)
    f = torch.randn(5, 4, 12, generator=g)  # like F_img of tiny (Hf=4, Wf=12)
    u = torch.rand(2000, generator=g) * 240 - 24  # also outside the image
    v = torch.rand(2000, generator=g) * 90 - 13
    a = geometry.sample_features(f, u, v)
    b = geometry.sample_features_direct(f, u, v)
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_grid_sample_is_exact_at_feature_pixel_centres():
    f = torch.arange(2 * 4 * 12, dtype=torch.float32).view(2, 4, 12)
    # pixel u = 16 i + 7.5 -> fx = i exactly
    i = torch.arange(12, dtype=torch.float32)
    j = torch.arange(4, dtype=torch.float32)
    jj, ii = torch.meshgrid(j, i, indexing="ij")
    s = geometry.sample_features(f, (16 * ii + 7.5).flatten(), (16 * jj + 7.5).flatten())
    torch.testing.assert_close(s, f.view(2, -1))


def test_cosine_written_out_matches_torch():
    g = torch.Generator().manual_seed(2)
    a = torch.rand(16, 300, generator=g)
    b = torch.rand(16, 300, generator=g)
    a[:, 0] = 0
    c = similarity(a, b, "cosine")
    torch.testing.assert_close(c, F.cosine_similarity(a, b, dim=0, eps=1e-8))
    assert c[0] == 0
    torch.testing.assert_close(similarity(a, b, "dot"), (a * b).sum(0))


def test_topk_descending_ties_to_lower_index():
    s = torch.tensor([0.5, 0.9, 0.5, 0.9, 0.1, 0.5])
    assert topk_desc(s, 4).tolist() == [1, 3, 0, 2]


def test_voxel_centres_flat_index():
    idx = torch.tensor([0, 1, 4, 4 * 3, (2 * 3 + 1) * 4 + 3])
    c = voxel_centres(idx, (5, 3, 4))
    assert c.tolist() == [[0.5, 0.5, 0.5], [0.5, 0.5, 1.5], [0.5, 1.5, 0.5], [1.5, 0.5, 0.5],
                          [2.5, 1.5, 3.5]]


def test_point_voxelisation_floor_and_bounds():
    cfg = load_config("tiny")
    pts = torch.tensor([[0.1, -25.5, -1.9, 0], [51.3, 0, 0, 0], [-0.1, 0, 0, 0],
                        [1.7, 0.1, 4.3, 0], [10, 30, 0, 0]])
    o = geometry.voxelize_points(cfg, pts)[0]
    assert o.sum() == 2
    assert o[0, 0, 0] == 1
    assert o[1, 16, 3] == 1


def test_voxel_head_explicit():
    cfg = load_config("tiny")
    m = build(cfg, 5)
    g = torch.Generator().manual_seed(3)
    f = torch.randn(cfg.channels, 4, 3, 2, generator=g)
    up = trilinear_explicit(f, cfg.upsample).float()
    x = up.permute(1, 2, 3, 0)
    mu = x.mean(-1, keepdim=True)
    var = ((x - mu) ** 2).mean(-1, keepdim=True)
    ln = (x - mu) / torch.sqrt(var + 1e-5) * m.head.norm.weight + m.head.norm.bias
    ref = (ln @ m.head.linear.weight.t() + m.head.linear.bias).permute(3, 0, 1, 2)
    ours = m.head.linear(m.head.norm(F.interpolate(f[None], scale_factor=2, mode="trilinear",
                                                   align_corners=False)[0].permute(1, 2, 3, 0))).permute(3, 0, 1, 2)
    torch.testing.assert_close(ours, ref, rtol=1e-4, atol=1e-4)


def test_projection_matrix_current_frame_is_p2_tr():
    cfg = load_config("tiny")
    calib = {"P2": np.arange(12.0).reshape(3, 4), "Tr": np.eye(4) * 2}
    calib["Tr"][3, 3] = 1
    poses = [np.eye(4), np.eye(4)]
    poses[1][0, 3] = 1.0
    mats = geometry.projection_matrices(cfg, calib, poses, 0)
    assert mats[1] is None  # offset -1 before the sequence start
    np.testing.assert_allclose(mats[0], calib["P2"] @ calib["Tr"])
    mats = geometry.projection_matrices(cfg, calib, poses, 1)
    T = np.linalg.inv(poses[0]) @ poses[1] @ calib["Tr"]
    np.testing.assert_allclose(mats[1], calib["P2"] @ T)
