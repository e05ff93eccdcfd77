"""Procedural street world (map frame: x forward along the road, y left, z up, metres).

The road centreline is y = yc(x), a sum of two gentle sinusoids.  A point's road
coordinates are (xr, t): t is the signed lateral offset from the centreline (left > 0),
xr the position along the road.  Cross-section on each side, from the centre outwards:
road (lanes of 3.5 m) | parking strip 2.3 m (parking, or other-ground, or sidewalk) |
sidewalk | green strip (terrain, trees, bushes, fence at its outer edge) | buildings |
terrain.  Side features change every SEG metres.  Everything is drawn from one seeded
numpy Generator, so a (seed, sequence) pair always gives the same world.
"""
from __future__ import annotations

import numpy as np

from .geom import BOX, CYL, ELL, Prim
from . import kitti

SEG = 20.0
LANE = 3.5
PARK_W = 2.3
CURB = 0.15
VELO_HEIGHT = 1.73  # the velodyne frame is level, 1.73 m above the road (KITTI)


class World:
    def __init__(self, seed, sequence, frames, speed=None):
        ss = np.random.SeedSequence([int(seed), int(sequence), 7])
        rng = np.random.default_rng(ss)
        self.rng = rng
        self.Tr = np.eye(4)
        self.Tr[:3] = kitti.parse_calib(kitti.CALIB_00)["Tr"]
        self.A1 = rng.uniform(2.0, 6.0)
        self.L1 = rng.uniform(280.0, 500.0)
        self.p1 = rng.uniform(0, 2 * np.pi)
        self.A2 = rng.uniform(0.0, 1.0)
        self.L2 = rng.uniform(120.0, 200.0)
        self.p2 = rng.uniform(0, 2 * np.pi)
        self.lanes = 1 if rng.random() < 0.6 else 2
        self.wr = LANE * self.lanes
        self.speed = float(speed) if speed else float(rng.uniform(0.5, 1.0))
        self.ego_t = -LANE / 2 if self.lanes == 1 else -LANE * (1.5 if rng.random() < 0.5 else 0.5)
        self.frames = int(frames)
        self.x_lo = -100.0
        self.x_hi = self.speed * self.frames + 200.0
        nseg = int(np.ceil((self.x_hi - self.x_lo) / SEG)) + 1
        self.nseg = nseg
        # per side (0: right t<0, 1: left t>0) and segment
        kind = rng.random((2, nseg))
        self.strip = np.where(kind < 0.5, 44, np.where(kind < 0.65, 49, 48))  # parking strip use
        self.ws = rng.uniform(2.0, 3.5, (2, nseg))
        self.wg = rng.uniform(0.6, 8.0, (2, nseg))
        self.fence = rng.random((2, nseg)) < 0.4
        self.sun = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0])
        el = rng.uniform(0.5, 1.0)
        self.sun = np.array([np.cos(el) * self.sun[0], np.cos(el) * self.sun[1], np.sin(el)])
        self.sky_tint = rng.uniform(0.9, 1.1, 3)
        self.static = []
        self.dynamic = []  # (builder, x0, t, v, params)
        self._build()
        self._sx = np.array([p.c[0] for p in self.static])

    # ------------------------------------------------------------ geometry
    def centre(self, x):
        w1 = 2 * np.pi / self.L1
        w2 = 2 * np.pi / self.L2
        yc = self.A1 * np.sin(w1 * x + self.p1) + self.A2 * np.sin(w2 * x + self.p2)
        dy = self.A1 * w1 * np.cos(w1 * x + self.p1) + self.A2 * w2 * np.cos(w2 * x + self.p2)
        return yc, dy

    def to_map(self, xr, t):
        yc, dy = self.centre(xr)
        psi = np.arctan(dy)
        return xr - t * np.sin(psi), yc + t * np.cos(psi), psi

    def road_coords(self, X, Y):
        yc, dy = self.centre(X)
        psi = np.arctan(dy)
        t = (Y - yc) * np.cos(psi)
        return X + t * np.sin(psi), t

    def seg_index(self, xr):
        return np.clip(np.floor((xr - self.x_lo) / SEG).astype(np.int64), 0, self.nseg - 1)

    def edges(self, side, seg):
        """lateral edges (|t|): road, strip, sidewalk, green (= building line)."""
        e_road = self.wr
        e_strip = e_road + PARK_W
        e_side = e_strip + self.ws[side, seg]
        e_green = e_side + self.wg[side, seg]
        return e_road, e_strip, e_side, e_green

    def ground(self, X, Y):
        """raw label and surface height of the ground at map points (X, Y)."""
        xr, t = self.road_coords(X, Y)
        at = np.abs(t)
        side = (t >= 0).astype(np.int64)
        seg = self.seg_index(xr)
        e_road, e_strip, e_side, _ = self.edges(side, seg)
        strip = self.strip[side, seg]
        lab = np.full(X.shape, 72, dtype=np.uint16)
        lab[at < e_side] = 48
        in_strip = (at >= e_road) & (at < e_strip)
        lab[in_strip] = strip[in_strip]
        road = at < e_road
        lab[road] = 40
        dash = np.mod(xr, 9.0) < 3.0
        mark = road & (np.abs(t) < 0.08) & dash
        mark |= road & (at > e_road - 0.3) & (at < e_road - 0.15)
        if self.lanes == 2:
            mark |= road & (np.abs(at - LANE) < 0.07) & dash
        lab[mark] = 60
        h = np.where((lab == 40) | (lab == 60) | (lab == 44) | (lab == 49), 0.0, CURB)
        return lab, h

    # ------------------------------------------------------------ content
    def _place(self, xr, t):
        X, Y, psi = self.to_map(xr, t)
        return float(X), float(Y), float(psi)

    def _add(self, kind, label, xr, t, z0, z1, hx, hy, yaw_off=0.0, tint=None, dst=None, ell_z=None):
        X, Y, psi = self._place(xr, t)
        tint = tint if tint is not None else self.rng.uniform(0.85, 1.15)
        if kind == ELL:
            p = Prim(ELL, label, (X, Y, ell_z), (hx, hy, (z1 - z0) / 2), psi + yaw_off, tint)
        else:
            p = Prim(kind, label, (X, Y, (z0 + z1) / 2), (hx, hy, (z1 - z0) / 2), psi + yaw_off, tint)
        (self.static if dst is None else dst).append(p)
        return p

    def _vehicle(self, kind, xr, t, dst, label=None, heading=0.0):
        """kind: car, truck, bus, moto.  Returns list of prims appended to dst."""
        rng = self.rng
        yo = heading
        tint = rng.uniform(0.7, 1.2)
        sgn = -1.0 if heading else 1.0
        if kind == "car":
            L, W = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9)
            lab = label or 10
            self._add(BOX, lab, xr, t, 0.15, 0.95, L / 2, W / 2, yo, tint, dst)
            self._add(BOX, lab, xr - sgn * 0.1 * L, t, 0.95, rng.uniform(1.4, 1.55), 0.27 * L, 0.45 * W, yo, tint * 0.9, dst)
        elif kind == "truck":
            L, W = rng.uniform(7.0, 9.5), 2.45
            lab = 18
            self._add(BOX, lab, xr + sgn * (L / 2 - 1.1), t, 0.4, 3.0, 1.1, W / 2, yo, tint, dst)
            self._add(BOX, lab, xr - sgn * 1.2, t, 0.6, rng.uniform(3.2, 3.7), (L - 2.4) / 2, W / 2, yo, tint, dst)
        elif kind == "bus":
            L, W = rng.uniform(6.0, 11.0), 2.5
            self._add(BOX, 20, xr, t, 0.3, rng.uniform(2.6, 3.2), L / 2, W / 2, yo, tint, dst)
        elif kind == "moto":
            self._add(BOX, 15, xr, t, 0.2, 1.1, 1.0, 0.35, yo, tint, dst)

    def _person(self, xr, t, z, label, dst=None):
        rng = self.rng
        r = rng.uniform(0.2, 0.27)
        hb = rng.uniform(1.1, 1.4)
        tint = rng.uniform(0.8, 1.2)
        self._add(CYL, label, xr, t, z, z + hb, r, r, 0.0, tint, dst)
        hr = rng.uniform(0.11, 0.13)
        self._add(ELL, label, xr, t, z + hb, z + hb + 2 * hr, hr, hr, 0.0, tint, dst, ell_z=z + hb + hr)

    def _build(self):
        rng = self.rng
        for seg in range(self.nseg):
            x0 = self.x_lo + seg * SEG
            for side in (0, 1):
                sg = 1.0 if side else -1.0
                e_road, e_strip, e_side, e_green = [float(v) for v in self.edges(side, seg)]
                strip = self.strip[side, seg]
                # parked vehicles
                if strip == 44:
                    x = x0 + rng.uniform(0.5, 3.0)
                    while x < x0 + SEG - 2.5:
                        u = rng.random()
                        if u < 0.18:
                            x += rng.uniform(3.0, 6.0)
                            continue
                        kind = "car" if u < 0.86 else ("truck" if u < 0.91 else ("bus" if u < 0.96 else "moto"))
                        ln = {"car": 4.6, "truck": 9.0, "bus": 9.0, "moto": 2.0}[kind]
                        self._vehicle(kind, x + ln / 2, sg * (e_road + PARK_W / 2), None,
                                      heading=0.0 if side == 0 else np.pi * (rng.random() < 0.3))
                        x += ln + rng.uniform(0.7, 2.5)
                # sidewalk: poles, signs, people, bicycles
                if rng.random() < 0.75:
                    xp = x0 + rng.uniform(0, SEG)
                    tp = sg * (e_strip + 0.35)
                    if rng.random() < 0.5:
                        hgt = rng.uniform(5.0, 7.5)
                        self._add(CYL, 80, xp, tp, 0.0, hgt, 0.09, 0.09)
                        if rng.random() < 0.4:
                            self._add(BOX, 81, xp, tp, 2.2, 2.8, 0.03, 0.3)
                    else:
                        self._add(CYL, 80, xp, tp, 0.0, 2.9, 0.05, 0.05)
                        zs = rng.uniform(2.1, 2.6)
                        if rng.random() < 0.5:
                            self._add(BOX, 81, xp, tp, zs, zs + 0.7, 0.03, 0.35)
                        else:
                            self._add(CYL, 81, xp + 0.06, tp, zs, zs + 0.04, 0.35, 0.35)  # round sign, flat disk
                for _ in range(rng.poisson(0.9)):
                    self._person(x0 + rng.uniform(0, SEG), sg * rng.uniform(e_strip + 0.6, e_side - 0.3), CURB, 30)
                if rng.random() < 0.3:
                    xb = x0 + rng.uniform(0, SEG)
                    self._add(BOX, 11, xb, sg * (e_strip + 0.9), CURB + 0.05, CURB + 1.05, 0.85, 0.06)
                # green strip: trees, bushes, fence
                wg = e_green - e_side
                if wg > 1.2:
                    for _ in range(rng.integers(1, 3)):
                        xt = x0 + rng.uniform(0, SEG)
                        tt = sg * (e_side + wg / 2)
                        self._tree(xt, tt, min(wg / 2 + 1.5, 3.2))
                    for _ in range(rng.poisson(1.0)):
                        rx = rng.uniform(0.5, 1.4)
                        rz = rng.uniform(0.4, 0.9)
                        self._add(ELL, 70, x0 + rng.uniform(0, SEG), sg * (e_side + rng.uniform(0.3, wg - 0.3)),
                                  0, 2 * rz, rx, rng.uniform(0.5, 1.4), rng.uniform(0, 3), ell_z=CURB + 0.3 * rz)
                if self.fence[side, seg] and wg > 0.8:
                    self._add(BOX, 51, x0 + SEG / 2, sg * (e_green - 0.1), CURB, CURB + rng.uniform(0.9, 1.7), SEG / 2 - 0.3, 0.05)
                # buildings / background trees
                if rng.random() < 0.75:
                    xa = x0 + rng.uniform(0.0, 3.0)
                    while xa < x0 + SEG - 4.0:
                        wb = min(rng.uniform(6.0, 20.0), x0 + SEG - xa)
                        dep = rng.uniform(8.0, 18.0)
                        tb = e_green + rng.uniform(0.3, 1.5)
                        hb = rng.uniform(4.0, 18.0)
                        self._add(BOX, 50, xa + wb / 2, sg * (tb + dep / 2), -0.3, hb, wb / 2, dep / 2)
                        xa += wb + rng.uniform(0.0, 4.0)
                else:
                    for _ in range(rng.integers(1, 4)):
                        self._tree(x0 + rng.uniform(0, SEG), sg * (e_green + rng.uniform(2.0, 14.0)), rng.uniform(2.0, 3.5))
                # moving road users (dynamic)
                u = rng.random()
                lane_t = sg * (e_road - 0.9)
                xd = x0 + rng.uniform(0, SEG)
                if side == 0:
                    # on the ego car's side two-wheelers keep the ego speed (never run over)
                    vb = vm = self.speed
                    ok = abs(xd) > 8.0
                else:
                    vb, vm, ok = -rng.uniform(0.3, 0.5), -rng.uniform(0.6, 1.0), True
                if u < 0.15 and ok:
                    self.dynamic.append(("bicyclist", xd, lane_t, vb, rng.random()))
                elif u < 0.2 and ok:
                    self.dynamic.append(("motorcyclist", xd, lane_t, vm, rng.random()))
            # oncoming traffic (left lanes), same-direction traffic (right lanes)
            for lane in range(self.lanes):
                tl = LANE * (lane + 0.5)
                if rng.random() < 0.55:
                    self.dynamic.append(("car" if rng.random() < 0.85 else ("truck" if rng.random() < 0.5 else "bus"),
                                         x0 + rng.uniform(0, SEG), tl, -rng.uniform(0.5, 1.3), rng.random()))
                if -tl != self.ego_t and rng.random() < 0.3:
                    self.dynamic.append(("car", x0 + rng.uniform(0, SEG), -tl, self.speed * rng.uniform(0.6, 1.0), rng.random()))
        # a car ahead of the ego car in its lane, keeping its distance
        if rng.random() < 0.7:
            self.dynamic.append(("car", rng.uniform(9.0, 30.0), self.ego_t, self.speed, rng.random()))

    def _tree(self, xr, t, rmax):
        rng = self.rng
        th = rng.uniform(1.8, 3.5)
        r = rng.uniform(0.12, 0.25)
        self._add(CYL, 71, xr, t, 0.0, th, r, r)
        rc = rng.uniform(1.2, max(rmax, 1.3))
        rz = rng.uniform(1.2, 2.5)
        self._add(ELL, 70, xr, t, 0, 2 * rz, rc, rc * rng.uniform(0.8, 1.2), rng.uniform(0, 3), ell_z=th + 0.7 * rz)

    # ------------------------------------------------------------ frames
    def ego_velo_at(self, xr):
        """4x4 velodyne -> map at road position xr of the ego lane: level, 1.73 m high."""
        X, Y, psi = self.to_map(xr, self.ego_t)
        c, s = np.cos(psi), np.sin(psi)
        T = np.eye(4)
        T[:3, 0] = (c, s, 0.0)
        T[:3, 1] = (-s, c, 0.0)
        T[:3, 3] = (X, Y, VELO_HEIGHT)
        return T

    def ego_cam0_at(self, xr):
        """4x4 cam0 -> map (cam0: x right, y down, z forward) = velo pose o inv(Tr)."""
        return self.ego_velo_at(xr) @ np.linalg.inv(self.Tr)

    def ego_cam0(self, f):
        return self.ego_cam0_at(self.speed * f)

    def prims(self, f, x_centre, back=80.0, ahead=160.0):
        """static prims near x_centre and the dynamic ones at frame f."""
        sel = np.nonzero((self._sx > x_centre - back) & (self._sx < x_centre + ahead))[0]
        out = [self.static[i] for i in sel]
        for (kind, x0, t, v, r) in self.dynamic:
            x = x0 + v * f
            if not (x_centre - back < x < x_centre + ahead):
                continue
            sub = np.random.default_rng(int(r * 2 ** 31))  # same shape every frame
            saved, self.rng = self.rng, sub
            heading = np.pi if v < 0 else 0.0
            if kind in ("car", "truck", "bus"):
                self._vehicle(kind, x, t, out, label=252 if kind == "car" else None, heading=heading)
            elif kind == "bicyclist":
                self._add(BOX, 31, x, t, 0.05, 1.0, 0.85, 0.08, dst=out)
                self._person(x, t, 0.8, 31, dst=out)
            elif kind == "motorcyclist":
                self._add(BOX, 32, x, t, 0.2, 1.1, 1.0, 0.35, dst=out)
                self._person(x, t, 0.9, 32, dst=out)
            self.rng = saved
        return out
