"""Voxel ground truth of a frame: labels, visibility (.invalid, .occluded), scan occupancy.

Grid: SemanticKITTI 256 x 256 x 32, 0.2 m, in the velodyne frame of the current frame,
origin (0, -25.6, -2.0) (current release), flat index (x * 256 + y) * 32 + z.
"""
from __future__ import annotations

import numpy as np

from . import kitti
from .render import Panorama

# painting order: later classes overwrite earlier ones where primitives overlap
PRIORITY = {50: 0, 70: 1, 72: 1, 51: 2, 71: 3, 20: 4, 18: 4, 10: 5, 252: 5, 15: 5, 11: 6,
            30: 7, 31: 7, 32: 7, 80: 8, 81: 9}

_CENTRES = None
SHELL = 0.6


def centres():
    global _CENTRES
    if _CENTRES is None:
        _CENTRES = kitti.voxel_centres_velo()
    return _CENTRES


def to_map(T_map_velo):
    C = centres()
    return C @ T_map_velo[:3, :3].T + T_map_velo[:3, 3]


def labels(world, prims, T_map_velo, Pm=None):
    """uint16 raw labels [256,256,32]."""
    if Pm is None:
        Pm = to_map(T_map_velo)
    L = np.zeros(kitti.GRID, dtype=np.uint16)
    X, Y = Pm[:, :, 8, 0], Pm[:, :, 8, 1]
    lab, h = world.ground(X, Y)
    zc = Pm[..., 2]
    g = (zc >= h[..., None] - 0.3) & (zc < h[..., None] + 0.1)
    L[g] = np.broadcast_to(lab[..., None], kitti.GRID)[g]
    R, t = T_map_velo[:3, :3], T_map_velo[:3, 3]
    G = np.array(kitti.GRID)
    for p in sorted(prims, key=lambda q: PRIORITY.get(q.label, 5)):
        q = (p.corners - t) @ R
        lo = np.floor((q.min(axis=0) - kitti.ORIGIN) / kitti.VOXEL).astype(int) - 1
        hi = np.floor((q.max(axis=0) - kitti.ORIGIN) / kitti.VOXEL).astype(int) + 2
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, G)
        if (hi <= lo).any():
            continue
        sl = (slice(lo[0], hi[0]), slice(lo[1], hi[1]), slice(lo[2], hi[2]))
        m = p.inside(Pm[sl])
        if p.label == 50 and m.any():
            # buildings are shells (facades and roof, 3 voxels thick), as in the real data
            m &= ~p.inside(Pm[sl], shrink=SHELL)
        if m.any():
            L[sl][m] = p.label
    return L


def visibility(world, frame, x_cur, Pm, views, pano_cur, pano_acc, m_occ=0.1, m_inv=0.17,
               max_range=120.0):
    """(.invalid, .occluded) bool grids, by line of sight against the scene geometry.

    occluded: the segment from the current velodyne origin to the voxel centre meets a
    surface (the voxel lies behind, or within m_occ in front of, the first surface in its
    direction); voxels in directions with nothing within max_range are not occluded.  Hit
    voxels count as occluded, as in the released files (.bin is a subset of .occluded).
    invalid: the voxel centre lies more than m_inv behind the first surface as seen from
    every viewpoint of an idealised accumulation: the current one and the ego lane `views`
    metres behind/ahead (SemanticKITTI accumulates the scans of the whole sequence).
    Surface voxels are therefore valid, voxels inside objects, under the ground or in the
    shadow of buildings from all viewpoints are invalid.
    """
    N = Pm.shape[:3]
    Pf = Pm.reshape(-1, 3)
    todo = np.arange(Pf.shape[0])
    invalid = np.ones(Pf.shape[0], dtype=bool)
    occluded = None
    for d in [0.0] + [v for v in views if v != 0.0]:
        T = world.ego_cam0_at(x_cur + d) @ world.Tr
        pano = Panorama(T, *(pano_cur if d == 0.0 else pano_acc))
        hits = pano.render(world, world.prims(frame, x_cur + d))
        D = np.where(hits.t < max_range, hits.t, np.inf)
        P = Pf[todo]
        Ps = (P - pano.o) @ pano.R
        r = np.linalg.norm(Ps, axis=1)
        row, col, ok = pano.lookup(Ps)
        dd = np.where(ok, D[row, col], np.inf)
        if d == 0.0:
            occluded = r > dd - m_occ
        seen = r <= dd + m_inv
        invalid[todo[seen]] = False
        todo = todo[~seen]
    return invalid.reshape(N), occluded.reshape(N)
