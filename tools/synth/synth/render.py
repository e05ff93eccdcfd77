"""Ray casting of the primitive world: pinhole cameras (KITTI P matrices) and LiDAR-style
panoramas.  Each primitive is tested only against the rays inside its bounding rectangle
in the image (projected, near-plane clipped box corners) or in the panorama (azimuth and
elevation bounds), so a 1241 x 376 frame costs about one second of numpy.
"""
from __future__ import annotations

import numpy as np

from .geom import INF
from .kitti import COLORS_BGR
from .scene import CURB

_EDGES = [(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1]

PALETTE = np.zeros((260, 3))
for _k, _v in COLORS_BGR.items():
    PALETTE[_k] = np.array(_v[::-1]) / 255.0


class Hits:
    def __init__(self, shape):
        self.t = np.full(shape, INF)
        self.label = np.zeros(shape, dtype=np.uint16)
        self.normal = np.zeros(shape + (3,))
        self.normal[..., 2] = 1.0
        self.tint = np.ones(shape)


def ground_hits(world, o, D, hits, max_dist=300.0):
    dz = D[..., 2]
    down = dz < -1e-9
    dzs = np.where(down, dz, -1.0)
    t0 = (0.0 - o[2]) / dzs
    t1 = (CURB - o[2]) / dzs
    P1 = o + t1[..., None] * D
    P0 = o + t0[..., None] * D
    lab1, h1 = world.ground(P1[..., 0], P1[..., 1])
    lab0, h0 = world.ground(P0[..., 0], P0[..., 1])
    raised1 = h1 > 0
    t = np.where(raised1, t1, t0)
    lab = np.where(raised1, lab1, lab0)
    face = (~raised1) & (h0 > 0)          # through a curb face
    t = np.where(face, t1, t)
    horiz = t * np.hypot(D[..., 0], D[..., 1])
    ok = down & (horiz < max_dist)
    hits.t = np.where(ok, t, INF)
    hits.label = np.where(ok, lab, 0).astype(np.uint16)
    seg = world.seg_index(np.where(ok, P0[..., 0], 0.0))
    hits.tint = np.where(ok, 0.94 + 0.12 * ((seg * 2654435761) % 1000) / 1000.0, 1.0)


def cast(world, prims, o, D, rects):
    """o: (3,) origin, D: (H, W, 3) map directions, rects(prim) -> list of (r0, r1, c0, c1)."""
    hits = Hits(D.shape[:2])
    ground_hits(world, o, D, hits)
    for p in prims:
        for (r0, r1, c0, c1) in rects(p):
            if r1 <= r0 or c1 <= c0:
                continue
            sub = D[r0:r1, c0:c1]
            t, n = p.intersect(o, sub)
            tv = hits.t[r0:r1, c0:c1]
            m = t < tv
            if not m.any():
                continue
            tv[m] = t[m]
            hits.label[r0:r1, c0:c1][m] = p.label
            hits.normal[r0:r1, c0:c1][m] = n[m]
            hits.tint[r0:r1, c0:c1][m] = p.tint
    return hits


# ---------------------------------------------------------------- cameras
class Camera:
    """Pinhole camera from a KITTI P (cam0 rectified coords -> pixels), pose cam0 -> map."""

    def __init__(self, P, width, height, T_map_cam0):
        self.P = P
        self.W, self.H = width, height
        K = P[:, :3]
        self.K = K
        self.tc = np.linalg.solve(K, P[:, 3])        # X_cam = X_cam0 + tc
        self.R = T_map_cam0[:3, :3]
        self.p = T_map_cam0[:3, 3]
        self.o = self.p + self.R @ (-self.tc)
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)
        dc = pix @ np.linalg.inv(K).T                  # z component == 1: t is depth
        self.dirs_cam = dc
        self.D = dc @ self.R.T

    def to_cam(self, X):
        return (X - self.p) @ self.R + self.tc

    def rects(self, prim, near=0.05):
        q = self.to_cam(prim.corners)
        z = q[:, 2]
        if (z <= near).all():
            return []
        pts = [q[z > near]]
        for a, b in _EDGES:
            if (z[a] > near) != (z[b] > near):
                s = (near - z[a]) / (z[b] - z[a])
                pts.append((q[a] + s * (q[b] - q[a]))[None])
        Q = np.concatenate(pts)
        uv = Q @ self.K.T
        uu = uv[:, 0] / uv[:, 2]
        vv = uv[:, 1] / uv[:, 2]
        c0 = max(int(np.floor(uu.min())) - 1, 0)
        c1 = min(int(np.ceil(uu.max())) + 2, self.W)
        r0 = max(int(np.floor(vv.min())) - 1, 0)
        r1 = min(int(np.ceil(vv.max())) + 2, self.H)
        return [(r0, r1, c0, c1)]

    def render(self, world, prims):
        return cast(world, prims, self.o, self.D, self.rects)


class Panorama:
    """Spherical range image around a LiDAR origin; rows = elevation (top first),
    columns = azimuth from -pi, directions in the sensor frame rotated to the map."""

    def __init__(self, T_map_sensor, el_max, el_min, d_el, d_az):
        self.R = T_map_sensor[:3, :3]
        self.o = T_map_sensor[:3, 3].copy()
        self.el_max, self.d_el, self.d_az = el_max, d_el, d_az
        self.nr = int(round((el_max - el_min) / d_el))
        self.nc = int(round(2 * np.pi / d_az))
        el = el_max - (np.arange(self.nr) + 0.5) * d_el
        az = -np.pi + (np.arange(self.nc) + 0.5) * d_az
        E, A = np.meshgrid(el, az, indexing="ij")
        v = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
        self.D = v @ self.R.T

    def rects(self, prim, margin=np.radians(1.0)):
        q = (prim.corners - self.o) @ self.R
        dmin, dmax = prim.horiz_dist_range(self.o)
        if dmax > 130.0 and dmin > 110.0:
            return []
        zt, zb = q[:, 2].max(), q[:, 2].min()
        dm = max(dmin, 1e-6)
        et = np.arctan2(zt, dm if zt > 0 else dmax) + margin
        eb = np.arctan2(zb, dmax if zb > 0 else dm) - margin
        r0 = max(int(np.floor((self.el_max - et) / self.d_el)), 0)
        r1 = min(int(np.ceil((self.el_max - eb) / self.d_el)) + 1, self.nr)
        if r1 <= r0:
            return []
        if dmin < 0.5:
            return [(r0, r1, 0, self.nc)]
        c = prim.c - self.o
        cq = c @ self.R
        ac = np.arctan2(cq[1], cq[0])
        rel = np.angle(np.exp(1j * (np.arctan2(q[:, 1], q[:, 0]) - ac)))
        a0 = ac + rel.min() - margin
        a1 = ac + rel.max() + margin
        c0 = int(np.floor((a0 + np.pi) / self.d_az))
        c1 = int(np.ceil((a1 + np.pi) / self.d_az)) + 1
        out = []
        for off in (-self.nc, 0, self.nc):
            lo, hi = max(c0 + off, 0), min(c1 + off, self.nc)
            if hi > lo:
                out.append((r0, r1, lo, hi))
        return out

    def render(self, world, prims):
        return cast(world, prims, self.o, self.D, self.rects)

    def lookup(self, P_sensor):
        """range-image bins of sensor-frame points: (row, col, inside_rows)."""
        r_h = np.hypot(P_sensor[..., 0], P_sensor[..., 1])
        el = np.arctan2(P_sensor[..., 2], r_h)
        az = np.arctan2(P_sensor[..., 1], P_sensor[..., 0])
        row = np.floor((self.el_max - el) / self.d_el).astype(np.int64)
        col = np.floor((az + np.pi) / self.d_az).astype(np.int64) % self.nc
        ok = (row >= 0) & (row < self.nr)
        return np.clip(row, 0, self.nr - 1), col, ok


# ---------------------------------------------------------------- shading
def _hash(ix, iy, iz, salt):
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ (salt * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return ((h >> 4) & 0xFFFF).astype(np.float64) / 65535.0


def _value_noise(P, cell, salt):
    q = np.floor(P / cell).astype(np.int64)
    return _hash(q[..., 0], q[..., 1], q[..., 2], salt)


def shade(world, cam, hits, rng, noise=0.012):
    """RGB uint8 image: class colours x texture x Lambert + sky gradient and haze."""
    H, W = hits.t.shape
    D = cam.D
    Dn = D / np.linalg.norm(D, axis=-1, keepdims=True)
    e = Dn[..., 2]
    horizon = np.array([0.80, 0.85, 0.92]) * world.sky_tint
    zenith = np.array([0.35, 0.55, 0.85]) * world.sky_tint
    a = np.clip(e * 3.0, 0.0, 1.0)[..., None]
    sky = horizon * (1 - a) + zenith * a
    hit = np.isfinite(hits.t)
    tt = np.where(hit, hits.t, 0.0)
    P = cam.o + tt[..., None] * D
    lab = hits.label
    base = PALETTE[lab]
    fine = _value_noise(P, 0.07, 1)
    coarse = _value_noise(P, 0.6, 2)
    strength = np.where((lab == 70) | (lab == 72), 0.22, 0.10)
    tex = 1.0 + strength * (fine - 0.5) * 2 + 0.08 * (coarse - 0.5) * 2
    n = hits.normal
    # building windows
    wall = (lab == 50) & (np.abs(n[..., 2]) < 0.5)
    along = P[..., 0] * -n[..., 1] + P[..., 1] * n[..., 0]
    win = wall & (np.mod(along, 3.0) > 0.8) & (np.mod(along, 3.0) < 2.2) \
        & (np.mod(P[..., 2], 3.2) > 1.0) & (np.mod(P[..., 2], 3.2) < 2.3)
    tex = np.where(win, 0.55, tex)
    lam = 0.45 + 0.55 * np.clip(n @ world.sun, 0.0, 1.0)
    col = base * (tex * lam * hits.tint)[..., None]
    dist = tt * np.linalg.norm(D, axis=-1)
    fog = (1.0 - np.exp(-dist / 350.0))[..., None]
    col = col * (1 - fog) + horizon * fog
    img = np.where(hit[..., None], col, sky)
    img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
