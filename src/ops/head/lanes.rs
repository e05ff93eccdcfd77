//! The cpu backend's head: the voxels of a z-row run as vector lanes (16 at a time),
//! each lane doing the reference's arithmetic in the reference's order, so the labels
//! and logits equal [`HeadSplat::reference`]'s bit for bit (tests/fast_cpu.rs). What
//! changes is the work around the sums: the trilinear blend, LayerNorm and the N x C
//! projection are loops over lanes the compiler vectorises, each Gaussian's rotation is
//! computed once instead of once per voxel, and the SH basis lives on the stack.

// Lane loops index several arrays by the lane on purpose (the vectorised form).
#![allow(clippy::needless_range_loop)]

use super::{splat_rotated, HeadSplat, PlaneOut};
use crate::ops::gaussian::GAUSSIAN_LEN;
use crate::ops::sh::rotation;
use crate::ops::upsample::{source, Taps};
use crate::tensor::HostTensor;

/// Voxels of a z-row computed together.
const LANES: usize = 16;

/// Each Gaussian's rotation matrix (what `splat_one` computes per voxel).
pub(super) fn rotations(g: &HostTensor) -> Vec<[[f32; 3]; 3]> {
    g.as_f32()
        .chunks_exact(GAUSSIAN_LEN)
        .map(|p| rotation(&p[6..10]))
        .collect()
}

/// Output x-plane `a` with the Gaussians `list` (anchor order) and their rotations.
pub(super) fn plane(
    head: &HeadSplat,
    [f, g, e]: [&HostTensor; 3],
    a: usize,
    list: &[usize],
    rot: &[[[f32; 3]; 3]],
) -> PlaneOut {
    let (c_n, x_n, y_n, z_n) = (f.shape[0], f.shape[1], f.shape[2], f.shape[3]);
    let u = head.upsample;
    let (yo, zo) = (y_n * u, z_n * u);
    let (n_n, j_n) = (head.classes, head.coeffs());
    let (plane, keep) = (yo * zo, head.keep_logits);
    let (fv, gv, ev) = (f.as_f32(), g.as_f32(), e.as_f32());
    let mut out = PlaneOut::new(plane, n_n, keep);
    // `Sum for f32` folds from this value (-0.0); the lanes start where it starts.
    let zero_sum: f32 = std::iter::empty::<f32>().sum();
    let tx = source(a, u, x_n);
    let mut feat = vec![[0.0f32; LANES]; c_n];
    let mut logits = vec![[0.0f32; LANES]; n_n];
    let mut gsum = vec![0.0f32; n_n];
    let mut column: Vec<usize> = Vec::with_capacity(list.len());
    for b in 0..yo {
        let ty = source(b, u, y_n);
        let cy = (b as f32 + 0.5) / u as f32;
        column.clear();
        column.extend(list.iter().copied().filter(|&k| {
            let p = &gv[k * GAUSSIAN_LEN..(k + 1) * GAUSSIAN_LEN];
            (cy - p[1]).abs() <= 3.0 * p[3].max(p[4]).max(p[5])
        }));
        for d0 in (0..zo).step_by(LANES) {
            let live = LANES.min(zo - d0);
            // Lanes past the row's end repeat its last voxel and are not stored.
            let tz: [Taps; LANES] = std::array::from_fn(|l| source((d0 + l).min(zo - 1), u, z_n));
            let z0: [usize; LANES] = tz.map(|t| t.0);
            let z1: [usize; LANES] = tz.map(|t| t.1);
            let lz: [f32; LANES] = tz.map(|t| t.2);
            let ((x0, x1, lx), (y0, y1, ly)) = (tx, ty);
            for (c, h) in feat.iter_mut().enumerate() {
                // The four source rows along z of this channel, then `blend`'s lerps
                // (z, then y, then x) per lane.
                let row = |i: usize, j: usize| &fv[((c * x_n + i) * y_n + j) * z_n..][..z_n];
                let (r00, r01, r10, r11) = (row(x0, y0), row(x0, y1), row(x1, y0), row(x1, y1));
                let lerp = |p: f32, q: f32, l: f32| p * (1.0 - l) + q * l;
                for l in 0..LANES {
                    let (a0, a1, w) = (z0[l], z1[l], lz[l]);
                    let v00 = lerp(r00[a0], r00[a1], w);
                    let v01 = lerp(r01[a0], r01[a1], w);
                    let v10 = lerp(r10[a0], r10[a1], w);
                    let v11 = lerp(r11[a0], r11[a1], w);
                    h[l] = lerp(lerp(v00, v01, ly), lerp(v10, v11, ly), lx);
                }
            }
            let mut mean = [zero_sum; LANES];
            for h in &feat {
                for l in 0..LANES {
                    mean[l] += h[l];
                }
            }
            mean.iter_mut().for_each(|m| *m /= c_n as f32);
            let mut var = [zero_sum; LANES];
            for h in &feat {
                for l in 0..LANES {
                    var[l] += (h[l] - mean[l]) * (h[l] - mean[l]);
                }
            }
            let inv: [f32; LANES] =
                std::array::from_fn(|l| 1.0 / (var[l] / c_n as f32 + head.eps).sqrt());
            for (c, h) in feat.iter_mut().enumerate() {
                let (w, bias) = (head.norm_weight[c], head.norm_bias[c]);
                for l in 0..LANES {
                    h[l] = (h[l] - mean[l]) * inv[l] * w + bias;
                }
            }
            for (n, s) in logits.iter_mut().enumerate() {
                let w = &head.linear_weight[n * c_n..(n + 1) * c_n];
                // A local accumulator (vectorised; through `s` it stays scalar).
                let mut acc = [0.0f32; LANES];
                for (wc, h) in w.iter().zip(&feat) {
                    for l in 0..LANES {
                        acc[l] += wc * h[l];
                    }
                }
                let bias = head.linear_bias[n];
                *s = acc.map(|v| v + bias);
            }
            for l in 0..live {
                let d = d0 + l;
                let idx = b * zo + d;
                let centre = [(a as f32 + 0.5) / u as f32, cy, (d as f32 + 0.5) / u as f32];
                gsum.fill(0.0);
                if head.with_gaussians {
                    for &i in &column {
                        splat_rotated(
                            &gv[i * GAUSSIAN_LEN..(i + 1) * GAUSSIAN_LEN],
                            &rot[i],
                            &ev[i * n_n * j_n..(i + 1) * n_n * j_n],
                            centre,
                            head.sh_degree,
                            &mut gsum,
                        );
                    }
                }
                out.put(idx, keep, &gsum, |n| logits[n][l]);
            }
        }
    }
    out
}
