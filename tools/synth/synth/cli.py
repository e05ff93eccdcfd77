"""Command line: write a synthetic SemanticKITTI sequence."""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from PIL import Image

from . import kitti, render, voxels
from .scene import World

# render / visibility settings per size
SIZES = {
    # image scale, current-scan panorama (el_max, el_min, d_el, d_az), accumulation panorama,
    # accumulation viewpoints (metres along the ego lane, relative to the current frame)
    "full": dict(scale=1.0,
                 pano_cur=(np.radians(75.0), np.radians(-75.0), np.radians(0.4), np.radians(0.4)),
                 pano_acc=(np.radians(75.0), np.radians(-75.0), np.radians(0.6), np.radians(0.6)),
                 views=(-45.0, -30.0, -15.0, 8.0, 16.0, 24.0, 32.0, 40.0, 50.0, 60.0, 75.0, 90.0, 105.0, 120.0)),
    "tiny": dict(scale=0.25,
                 pano_cur=(np.radians(75.0), np.radians(-75.0), np.radians(1.0), np.radians(1.0)),
                 pano_acc=(np.radians(75.0), np.radians(-75.0), np.radians(1.0), np.radians(1.0)),
                 views=(-30.0, -15.0, 8.0, 16.0, 32.0, 50.0, 75.0, 105.0)),
}

REFLECT = np.zeros(260)
for _k, _v in {10: 0.5, 252: 0.5, 11: 0.3, 15: 0.4, 18: 0.45, 20: 0.45, 30: 0.25, 31: 0.25, 32: 0.25,
               40: 0.2, 60: 0.8, 44: 0.22, 48: 0.3, 49: 0.25, 50: 0.35, 51: 0.3, 70: 0.15, 71: 0.2,
               72: 0.18, 80: 0.6, 81: 0.9}.items():
    REFLECT[_k] = _v


def frame_rng(seed, seq, frame, what):
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(seq), int(frame), what]))


def pseudo_lidar(cam, hits, Tr, rng, stride=2, max_depth=80.0, noise=1.0):
    """Back-project every stride-th cam pixel's depth (noisy) into the velodyne frame."""
    z = hits.t[::stride, ::stride]
    lab = hits.label[::stride, ::stride]
    H, W = z.shape
    v, u = np.meshgrid(np.arange(H) * stride, np.arange(W) * stride, indexing="ij")
    ok = np.isfinite(z) & (z < max_depth)
    z, lab, u, v = z[ok], lab[ok], u[ok].astype(np.float64), v[ok].astype(np.float64)
    n = z.shape[0]
    u = u + rng.uniform(-0.5, 0.5, n)
    v = v + rng.uniform(-0.5, 0.5, n)
    sigma = noise * (0.01 + 0.0002 * z * z)
    z = np.maximum(z + rng.normal(0.0, 1.0, n) * sigma, 0.5)
    Kinv = np.linalg.inv(cam.K)
    Xc = np.stack([u, v, np.ones(n)], axis=1) @ Kinv.T * z[:, None]
    X0 = Xc - cam.tc
    Tinv = np.linalg.inv(Tr)
    Xv = X0 @ Tinv[:3, :3].T + Tinv[:3, 3]
    refl = np.clip(REFLECT[lab] + rng.normal(0.0, 0.05, n), 0.0, 1.0)
    return np.concatenate([Xv, refl[:, None]], axis=1).astype(np.float32)


def depth_png(hits):
    z = hits.t
    ok = np.isfinite(z) & (z * 256.0 < 65535.0)
    d = np.where(ok, np.round(z * 256.0), 0).astype(np.uint16)
    return Image.fromarray(d)


def save_png(img, path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    img.save(path, format="PNG", optimize=False, compress_level=6)


def generate(out, sequence="00", frames=10, seed=1, size="full", image3=True, depth=True,
             lidar_noise=1.0, log=print):
    cfg = SIZES[size]
    seq_dir = os.path.join(out, "sequences", sequence)
    os.makedirs(seq_dir, exist_ok=True)
    seq_num = int(sequence)
    world = World(seed, seq_num, frames)
    calib = kitti.parse_calib(kitti.CALIB_00)
    ctext = kitti.calib_text(cfg["scale"])
    cal_s = kitti.parse_calib(ctext)
    W = int(round(kitti.IMAGE_W * cfg["scale"]))
    H = int(round(kitti.IMAGE_H * cfg["scale"]))
    Tr = np.eye(4)
    Tr[:3] = calib["Tr"]
    with open(os.path.join(seq_dir, "calib.txt"), "w") as f:
        f.write(ctext)
    T0inv = np.linalg.inv(world.ego_cam0(0))
    with open(os.path.join(seq_dir, "poses.txt"), "w") as f:
        for i in range(frames):
            P = (T0inv @ world.ego_cam0(i))[:3].reshape(-1)
            f.write(" ".join(f"{x:.9e}" for x in P) + "\n")
    with open(os.path.join(seq_dir, "times.txt"), "w") as f:
        for i in range(frames):
            f.write(f"{i * 0.1:.6e}\n")
    stats = []
    for i in range(frames):
        t0 = time.time()
        name = f"{i:06d}"
        T_map_cam0 = world.ego_cam0(i)
        x_cur = world.speed * i
        prims = world.prims(i, x_cur)
        cam = render.Camera(cal_s["P2"], W, H, T_map_cam0)
        hits = cam.render(world, prims)
        img = render.shade(world, cam, hits, frame_rng(seed, seq_num, i, 1))
        save_png(Image.fromarray(img), os.path.join(seq_dir, "image_2", name + ".png"))
        if depth:
            save_png(depth_png(hits), os.path.join(seq_dir, "depth", name + ".png"))
        if image3:
            cam3 = render.Camera(cal_s["P3"], W, H, T_map_cam0)
            h3 = cam3.render(world, prims)
            img3 = render.shade(world, cam3, h3, frame_rng(seed, seq_num, i, 3))
            save_png(Image.fromarray(img3), os.path.join(seq_dir, "image_3", name + ".png"))
        t_img = time.time() - t0
        pts = pseudo_lidar(cam, hits, Tr, frame_rng(seed, seq_num, i, 2), noise=lidar_noise)
        kitti.write_bytes(os.path.join(seq_dir, "velodyne", name + ".bin"), pts.tobytes())
        T_map_velo = T_map_cam0 @ Tr
        Pm = voxels.to_map(T_map_velo)
        L = voxels.labels(world, prims, T_map_velo, Pm)
        t_lab = time.time() - t0 - t_img
        occ = kitti.voxelize(pts[:, :3].astype(np.float64))
        invalid, occluded = voxels.visibility(world, i, x_cur, Pm, cfg["views"], cfg["pano_cur"], cfg["pano_acc"])
        occluded |= occ
        invalid &= ~occ
        vd = os.path.join(seq_dir, "voxels")
        kitti.write_bytes(os.path.join(vd, name + ".label"), L.astype("<u2").tobytes())
        kitti.write_bytes(os.path.join(vd, name + ".bin"), kitti.pack_bits(occ))
        kitti.write_bytes(os.path.join(vd, name + ".invalid"), kitti.pack_bits(invalid))
        kitti.write_bytes(os.path.join(vd, name + ".occluded"), kitti.pack_bits(occluded))
        dt = time.time() - t0
        cls = np.unique(np.array([kitti.LEARNING_MAP.get(int(v), 0) for v in np.unique(L)]))
        ncls = int((cls > 0).sum())
        st = dict(frame=i, seconds=dt, t_images=t_img, t_labels=t_lab, t_vis=dt - t_img - t_lab,
                  classes=ncls, invalid=float(invalid.mean()), occluded=float(occluded.mean()),
                  bin=int(occ.sum()), points=int(pts.shape[0]))
        stats.append(st)
        log(f"[synth] seq {sequence} frame {i + 1}/{frames} ({name}): {dt:.2f} s "
            f"(images {t_img:.2f}, labels {t_lab:.2f}, visibility {dt - t_img - t_lab:.2f}); "
            f"{ncls} classes, invalid {100 * st['invalid']:.1f}%, occluded {100 * st['occluded']:.1f}%, "
            f"{st['points']} points, {st['bin']} scan voxels")
    return stats


def main(argv=None):
    ap = argparse.ArgumentParser(prog="synth", description=__doc__)
    ap.add_argument("--out", required=True, help="dataset root (ROOT/sequences/SS/...)")
    ap.add_argument("--sequence", default="00", help="two-digit sequence id (default 00)")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--size", choices=sorted(SIZES), default="full",
                    help="full: 1241x376 images, real calib; tiny: quarter-size images (tests)")
    ap.add_argument("--no-image3", action="store_true", help="skip the right image image_3")
    ap.add_argument("--no-depth", action="store_true", help="skip depth/NNNNNN.png")
    ap.add_argument("--lidar-noise", type=float, default=1.0, help="scale of the pseudo-LiDAR depth noise")
    a = ap.parse_args(argv)
    if len(a.sequence) != 2 or not a.sequence.isdigit():
        ap.error("--sequence must be two digits, e.g. 00")
    t = time.time()
    stats = generate(a.out, a.sequence, a.frames, a.seed, a.size, not a.no_image3, not a.no_depth,
                     a.lidar_noise, log=lambda s: print(s, flush=True))
    n = max(len(stats), 1)
    print(f"[synth] done: {len(stats)} frames in {time.time() - t:.1f} s "
          f"({sum(s['seconds'] for s in stats) / n:.2f} s/frame)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
