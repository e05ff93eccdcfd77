"""SH basis (3DGS constants) against closed-form real spherical harmonics, L <= 3."""
import math

import numpy as np
import torch

from sphere_ref.sh import sh_basis


def assoc_legendre(l, m, x):
    """P_l^m(x) with the Condon-Shortley phase, m >= 0 (standard recurrence)."""
    pmm = np.ones_like(x)
    if m > 0:
        somx2 = np.sqrt((1 - x) * (1 + x))
        fact = 1.0
        for _ in range(m):
            pmm = -pmm * fact * somx2
            fact += 2.0
    if l == m:
        return pmm
    pmmp1 = x * (2 * m + 1) * pmm
    if l == m + 1:
        return pmmp1
    pll = None
    for ll in range(m + 2, l + 1):
        pll = ((2 * ll - 1) * x * pmmp1 - (ll + m - 1) * pmm) / (ll - m)
        pmm, pmmp1 = pmmp1, pll
    return pll


def real_sh(l, m, theta, phi):
    K = lambda l, m: math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))  # noqa: E731
    x = np.cos(theta)
    if m == 0:
        return K(l, 0) * assoc_legendre(l, 0, x)
    if m > 0:
        return math.sqrt(2) * K(l, m) * np.cos(m * phi) * assoc_legendre(l, m, x)
    return math.sqrt(2) * K(l, -m) * np.sin(-m * phi) * assoc_legendre(l, -m, x)


def test_sh_matches_closed_form_real_sh():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = np.concatenate([d, np.eye(3), -np.eye(3)], 0)
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    Y = sh_basis(torch.from_numpy(d), 3).numpy()
    assert Y.shape == (d.shape[0], 16)
    for l in range(4):
        for m in range(-l, l + 1):
            j = l * l + l + m
            ref = real_sh(l, m, theta, phi)
            np.testing.assert_allclose(Y[:, j], ref, rtol=1e-12, atol=1e-12, err_msg=f"l={l} m={m}")


def test_sh_degree_prefix_and_count():
    d = torch.nn.functional.normalize(torch.randn(10, 3, dtype=torch.float64), dim=1)
    full = sh_basis(d, 3)
    for L in range(4):
        y = sh_basis(d, L)
        assert y.shape[-1] == (L + 1) ** 2
        assert torch.equal(y, full[:, : (L + 1) ** 2])


def test_sh_orthonormal_on_sphere():
    # Monte-Carlo-free check: Lebedev-like dense grid integration
    n = 400
    th = (np.arange(n) + 0.5) * np.pi / n
    ph = (np.arange(2 * n) + 0.5) * np.pi / n
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    w = (np.sin(T) * (np.pi / n) ** 2).reshape(-1)
    Y = sh_basis(torch.from_numpy(d), 3).numpy()
    G = (Y * w[:, None]).T @ Y
    np.testing.assert_allclose(G, np.eye(16), atol=1e-4)
