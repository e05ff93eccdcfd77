"""Primitives of the synthetic world: oriented boxes, vertical cylinders, ellipsoids.

Every primitive lives in a local frame: rotation `yaw` about the map z axis, centre `c`,
half sizes `h` (box: half extents; cylinder: radius h[0] (= h[1]) and half height h[2];
ellipsoid: semi-axes).  Ray intersection works on many rays sharing one origin (a camera
centre or a LiDAR origin), directions need not be unit length: the returned parameter t
is in units of the direction vectors.
"""
from __future__ import annotations

import numpy as np

BOX, CYL, ELL = 0, 1, 2
EPS = 1e-3
INF = np.float64(np.inf)


class Prim:
    __slots__ = ("kind", "label", "c", "h", "yaw", "R", "tint", "corners", "vox_h")

    def __init__(self, kind, label, c, h, yaw=0.0, tint=1.0):
        self.kind = kind
        self.label = int(label)
        self.c = np.asarray(c, dtype=np.float64)
        self.h = np.asarray(h, dtype=np.float64)
        self.yaw = float(yaw)
        cs, sn = np.cos(self.yaw), np.sin(self.yaw)
        self.R = np.array([[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]])
        self.tint = float(tint)
        sgn = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        self.corners = self.c + (sgn * self.h) @ self.R.T
        # sizes used for voxelisation: grown by half a voxel (0.2 m grid), so that a voxel
        # is occupied when the primitive meets the voxel's cube (not only its centre):
        # every voxel a surface point falls in is labelled, thin poles fill one voxel
        self.vox_h = self.h + 0.1

    # ------------------------------------------------------------------ rays
    def intersect(self, o, d):
        """o: (3,) ray origin, d: (..., 3) directions (map frame).

        Returns t (...,) (inf where no hit) and the unit normal (..., 3) in the map frame.
        """
        shp = d.shape[:-1]
        d = d.reshape(-1, 3)
        ol = (o - self.c) @ self.R
        dl = d @ self.R
        h = self.h
        n = dl.shape[0]
        nl = np.zeros((n, 3))
        if self.kind == BOX:
            dd = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
            inv = 1.0 / dd
            t1 = (-h - ol) * inv
            t2 = (h - ol) * inv
            tmn = np.minimum(t1, t2)
            tmx = np.maximum(t1, t2)
            tn = tmn.max(axis=1)
            tf = tmx.min(axis=1)
            hit = (tn <= tf) & (tn > EPS)
            t = np.where(hit, tn, INF)
            ax = tmn.argmax(axis=1)
            rows = np.arange(n)
            nl[rows, ax] = -np.sign(dd[rows, ax])
        elif self.kind == CYL:
            r, hz = h[0], h[2]
            A = dl[:, 0] ** 2 + dl[:, 1] ** 2
            A = np.where(A < 1e-18, 1e-18, A)
            B = 2.0 * (ol[0] * dl[:, 0] + ol[1] * dl[:, 1])
            C = ol[0] ** 2 + ol[1] ** 2 - r * r
            disc = B * B - 4 * A * C
            sq = np.sqrt(np.maximum(disc, 0.0))
            ts = (-B - sq) / (2 * A)
            zs = ol[2] + ts * dl[:, 2]
            ok = (disc > 0) & (ts > EPS) & (np.abs(zs) <= hz)
            t = np.where(ok, ts, INF)
            px = ol[0] + ts * dl[:, 0]
            py = ol[1] + ts * dl[:, 1]
            nl[:, 0] = px / r
            nl[:, 1] = py / r
            dz = np.where(np.abs(dl[:, 2]) < 1e-12, 1e-12, dl[:, 2])
            for zc, sg in ((hz, 1.0), (-hz, -1.0)):
                tc = (zc - ol[2]) / dz
                qx = ol[0] + tc * dl[:, 0]
                qy = ol[1] + tc * dl[:, 1]
                okc = (tc > EPS) & (qx * qx + qy * qy <= r * r) & (tc < t)
                t = np.where(okc, tc, t)
                nl[okc] = (0.0, 0.0, sg)
        else:
            o2 = ol / h
            d2 = dl / h
            A = (d2 * d2).sum(axis=1)
            B = 2.0 * (d2 @ o2)
            C = o2 @ o2 - 1.0
            disc = B * B - 4 * A * C
            sq = np.sqrt(np.maximum(disc, 0.0))
            ts = (-B - sq) / (2 * A)
            ok = (disc > 0) & (ts > EPS)
            t = np.where(ok, ts, INF)
            p = o2 + ts[:, None] * d2
            nl = p / h
            nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-12)
        nw = nl @ self.R.T
        return t.reshape(shp), nw.reshape(shp + (3,))

    # ------------------------------------------------------------- voxels
    def inside(self, P, shrink=0.0):
        """P: (..., 3) map points -> bool (...), with the voxelisation sizes (less shrink)."""
        pl = (P - self.c) @ self.R
        h = self.vox_h - shrink
        if self.kind == BOX:
            return (np.abs(pl[..., 0]) <= h[0]) & (np.abs(pl[..., 1]) <= h[1]) & (np.abs(pl[..., 2]) <= h[2])
        if self.kind == CYL:
            return (pl[..., 0] ** 2 + pl[..., 1] ** 2 <= h[0] ** 2) & (np.abs(pl[..., 2]) <= h[2])
        q = pl / h
        return (q * q).sum(axis=-1) <= 1.0

    def horiz_dist_range(self, o):
        """(min, max) horizontal distance from point o to the primitive's footprint box."""
        ol = (o - self.c) @ self.R
        dx = max(abs(ol[0]) - self.h[0], 0.0)
        dy = max(abs(ol[1]) - self.h[1], 0.0)
        dmin = float(np.hypot(dx, dy))
        dmax = float(np.hypot(abs(ol[0]) + self.h[0], abs(ol[1]) + self.h[1]))
        return dmin, dmax
