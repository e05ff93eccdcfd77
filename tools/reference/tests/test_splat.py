"""Splatting against a brute-force loop; the 3-sigma cube cut-off (SPEC 4.5)."""
import math

import torch

from sphere_ref.sh import sh_basis
from sphere_ref.splat import quat_to_rotmat, splat_gaussians


def brute_force(mean, scale, rot, opacity, f_exp, grid, u, L):
    K, N, J = f_exp.shape
    V = torch.zeros((N,) + tuple(grid), dtype=torch.float64)
    for i in range(K):
        w, x, y, z = [float(t) for t in rot[i]]
        R = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
             [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
             [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
        m = [float(t) for t in mean[i]]
        s = [float(t) for t in scale[i]]
        r = 3 * max(s)
        for a in range(grid[0]):
            for b in range(grid[1]):
                for c in range(grid[2]):
                    p = ((a + 0.5) / u, (b + 0.5) / u, (c + 0.5) / u)
                    d = [p[k] - m[k] for k in range(3)]
                    if max(abs(t) for t in d) > r:
                        continue
                    rd = [sum(R[l][k] * d[l] for l in range(3)) for k in range(3)]
                    q = sum((rd[k] / s[k]) ** 2 for k in range(3))
                    nrm = max(math.sqrt(sum(t * t for t in d)), 1e-6)
                    Y = sh_basis(torch.tensor([[t / nrm for t in d]], dtype=torch.float64), L)[0]
                    g = float(opacity[i]) * math.exp(-q / 2)
                    for n in range(N):
                        V[n, a, b, c] += g * float((f_exp[i, n].double() * Y).sum())
    return V


def random_gaussians(K, N, L, fgrid, seed, smax=1.0):
    g = torch.Generator().manual_seed(seed)
    mean = torch.rand(K, 3, generator=g) * torch.tensor(fgrid, dtype=torch.float32)
    scale = smax * torch.sigmoid(torch.randn(K, 3, generator=g))
    r = torch.randn(K, 4, generator=g)
    rot = r / r.norm(dim=1, keepdim=True)
    op = torch.sigmoid(torch.randn(K, generator=g))
    f = torch.randn(K, N, (L + 1) ** 2, generator=g)
    return mean, scale, rot, op, f


def test_splat_matches_brute_force():
    fgrid, u, L, N, K = (5, 4, 3), 2, 1, 3, 6
    grid = [d * u for d in fgrid]
    args = random_gaussians(K, N, L, fgrid, 0)
    V = splat_gaussians(*args, grid, u, L)
    Vb = brute_force(*args, grid, u, L)
    assert V.shape == Vb.shape
    assert (V != 0).any()
    torch.testing.assert_close(V.double(), Vb, rtol=1e-5, atol=1e-5)


def test_splat_matches_brute_force_degree3_u4():
    fgrid, u, L, N, K = (3, 3, 2), 4, 3, 2, 4
    grid = [d * u for d in fgrid]
    args = random_gaussians(K, N, L, fgrid, 1)
    V = splat_gaussians(*args, grid, u, L)
    Vb = brute_force(*args, grid, u, L)
    torch.testing.assert_close(V.double(), Vb, rtol=1e-5, atol=1e-5)


def test_cube_cutoff_is_inf_norm_box_with_closed_boundary():
    # u = 2: output centres at 0.25, 0.75, ... ; mean 2.75, max scale 0.5 -> r = 1.5
    u, L = 2, 0
    mean = torch.tensor([[2.75, 2.75, 2.75]])
    scale = torch.tensor([[0.5, 0.25, 0.125]])
    rot = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    op = torch.tensor([1.0])
    f = torch.ones(1, 1, 1)
    V = splat_gaussians(mean, scale, rot, op, f, (12, 12, 12), u, L)[0]
    cen = (torch.arange(12) + 0.5) / u
    inside = ((cen - 2.75).abs() <= 1.5)
    # |x - m|_inf <= 3 max(s), boundary included: centres 1.25 .. 4.25 -> indices 2 .. 8
    assert inside.nonzero().flatten().tolist() == list(range(2, 9))
    box = inside[:, None, None] & inside[None, :, None] & inside[None, None, :]
    assert (V[~box] == 0).all()
    assert (V[box] > 0).all()  # every voxel of the cube gets a contribution, corners too
    # a corner at Euclidean distance 1.5*sqrt(3) > r is still inside the cube
    assert V[2, 2, 2] > 0 and V[8, 8, 8] > 0 and V[1, 5, 5] == 0 and V[9, 5, 5] == 0
    # value at a boundary voxel, d = (-1.5, 0, 0): q = (1.5 / 0.5)^2 = 9
    assert math.isclose(V[2, 5, 5].item(), 0.28209479177387814 * math.exp(-4.5), rel_tol=1e-6)


def test_cutoff_uses_max_scale_on_every_axis():
    u, L = 2, 0
    mean = torch.tensor([[3.0, 3.0, 3.0]])
    scale = torch.tensor([[1.0, 0.5, 0.5]])  # r = 3 max(s) = 3 on every axis
    rot = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    V = splat_gaussians(mean, scale, rot, torch.tensor([1.0]), torch.ones(1, 1, 1), (14, 14, 14), u, L)[0]
    # along y: centre 5.75 (|d| = 2.75 > 3 * s_y = 1.5 but <= 3) is inside, 6.25 is not
    assert V[6, 11, 6] > 0
    assert V[6, 12, 6] == 0
    assert V[6, 0, 6] > 0  # centre 0.25, |d| = 2.75


def test_rotation_convention_and_order():
    q = torch.nn.functional.normalize(torch.randn(5, 4), dim=1)
    R = quat_to_rotmat(q)
    eye = torch.eye(3).expand(5, 3, 3)
    torch.testing.assert_close(R @ R.transpose(1, 2), eye, atol=1e-5, rtol=0)
    # rotation by 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45) maps x -> y
    c = math.sqrt(0.5)
    R = quat_to_rotmat(torch.tensor([[c, 0.0, 0.0, c]]))[0]
    torch.testing.assert_close(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6, rtol=0)


def test_sum_in_anchor_order():
    fgrid, u, L, N, K = (4, 4, 2), 2, 1, 2, 5
    grid = [d * u for d in fgrid]
    mean, scale, rot, op, f = random_gaussians(K, N, L, fgrid, 2)
    V = splat_gaussians(mean, scale, rot, op, f, grid, u, L)
    acc = torch.zeros_like(V)
    for i in range(K):
        acc = acc + splat_gaussians(mean[i:i + 1], scale[i:i + 1], rot[i:i + 1], op[i:i + 1], f[i:i + 1], grid, u, L)
    assert torch.equal(V, acc)
