//! FLoSP-style lifting (SPEC §4.2): project every feature voxel centre into each
//! frame's image and sample its features bilinearly; average over the valid frames.
//! The numeric conventions are those of tools/reference (geometry.py): centres
//! `origin + (i + 0.5) * vs` in f32, `q = M[:, :3] p + M[:, 3]` in f32, valid when
//! `q.z > 0.1` and the pixel lies in the cropped image, sampling at feature pixel
//! `((u + 0.5) / 16 - 0.5, (v + 0.5) / 16 - 0.5)` with zero outside.

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

/// Largest number of frames (config offsets) one lifting handles.
pub const MAX_FRAMES: usize = 8;
/// Values per frame in the projection input: M (3x4 row-major), then 1 if present.
pub const PROJ_STRIDE: usize = 16;

/// Inputs: image features `[T, C, Hf, Wf]` and projections `[T, 16]`.
/// Outputs: `F_lift [C, X, Y, Z]` and the FOV mask `[X, Y, Z]` (u32, current frame).
#[derive(Clone, Debug)]
pub struct Lift {
    pub grid: [usize; 3],
    pub origin: [f32; 3],
    pub voxel_size: f32,
    /// Cropped image size (height, width) that bounds a valid pixel.
    pub image: [usize; 2],
    pub stride: f32,
}

/// One frame's bilinear taps for one voxel, or `None` when it is not valid.
fn taps(
    lift: &Lift,
    proj: &[f32],
    voxel: [usize; 3],
    hf: usize,
    wf: usize,
) -> Option<[(usize, f32, bool); 4]> {
    if proj[12] == 0.0 {
        return None;
    }
    let mut p = [0.0f32; 3];
    for k in 0..3 {
        p[k] = lift.origin[k] + (voxel[k] as f32 + 0.5) * lift.voxel_size;
    }
    let row = |r: usize| {
        proj[4 * r] * p[0] + proj[4 * r + 1] * p[1] + proj[4 * r + 2] * p[2] + proj[4 * r + 3]
    };
    let (qx, qy, qz) = (row(0), row(1), row(2));
    let (u, v) = (qx / qz, qy / qz);
    let [h, w] = lift.image;
    if !(qz > 0.1 && u >= 0.0 && u < w as f32 && v >= 0.0 && v < h as f32) {
        return None;
    }
    let fx = (u + 0.5) / lift.stride - 0.5;
    let fy = (v + 0.5) / lift.stride - 0.5;
    let (x0, y0) = (fx.floor(), fy.floor());
    let (ax, ay) = (fx - x0, fy - y0);
    let mut out = [(0usize, 0.0f32, false); 4];
    let mut t = 0;
    for (dy, wy) in [(0.0, 1.0 - ay), (1.0, ay)] {
        for (dx, wx) in [(0.0, 1.0 - ax), (1.0, ax)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            let inside = xi >= 0.0 && xi < wf as f32 && yi >= 0.0 && yi < hf as f32;
            let idx = if inside {
                yi as usize * wf + xi as usize
            } else {
                0
            };
            out[t] = (idx, wx * wy, inside);
            t += 1;
        }
    }
    Some(out)
}

impl Lift {
    pub fn shapes(&self, feats: &[usize], proj: &[usize]) -> Result<Vec<Vec<usize>>, OpError> {
        if feats.len() != 4
            || proj != [feats[0], PROJ_STRIDE]
            || feats[0] == 0
            || feats[0] > MAX_FRAMES
        {
            return op_err(format!(
                "lift takes features [T <= {MAX_FRAMES}, C, Hf, Wf] and projections [T, {PROJ_STRIDE}], got {feats:?} and {proj:?}"
            ));
        }
        let [x, y, z] = self.grid;
        Ok(vec![vec![feats[1], x, y, z], vec![x, y, z]])
    }

    pub fn cpu(&self, feats: &HostTensor, proj: &HostTensor) -> Vec<HostTensor> {
        let (t_n, c_n, hf, wf) = (
            feats.shape[0],
            feats.shape[1],
            feats.shape[2],
            feats.shape[3],
        );
        let [gx, gy, gz] = self.grid;
        let v_n = gx * gy * gz;
        let (f, pm) = (feats.as_f32(), proj.as_f32());
        let mut lifted = vec![0.0f32; c_n * v_n];
        let mut fov = vec![0u32; v_n];
        for v in 0..v_n {
            let voxel = [v / (gy * gz), (v / gz) % gy, v % gz];
            let mut acc = vec![0.0f32; c_n];
            let mut count = 0u32;
            for t in 0..t_n {
                let Some(taps) = taps(
                    self,
                    &pm[t * PROJ_STRIDE..(t + 1) * PROJ_STRIDE],
                    voxel,
                    hf,
                    wf,
                ) else {
                    continue;
                };
                if t == 0 {
                    fov[v] = 1;
                }
                count += 1;
                for (c, a) in acc.iter_mut().enumerate() {
                    let plane = &f[(t * c_n + c) * hf * wf..(t * c_n + c + 1) * hf * wf];
                    let mut s = 0.0f32;
                    for &(idx, w, inside) in &taps {
                        let value = if inside { plane[idx] } else { 0.0 };
                        s += value * w;
                    }
                    *a += s;
                }
            }
            if count > 0 {
                for c in 0..c_n {
                    lifted[c * v_n + v] = acc[c] / count as f32;
                }
            }
        }
        vec![
            HostTensor::f32(&[c_n, gx, gy, gz], lifted),
            HostTensor::u32(&[gx, gy, gz], fov),
        ]
    }

    pub fn launch(&self, feats: &[usize]) -> Launch {
        let [gx, gy, gz] = self.grid;
        let params = [
            feats[0] as u32,
            feats[1] as u32,
            feats[2] as u32,
            feats[3] as u32,
            gx as u32,
            gy as u32,
            gz as u32,
            self.image[0] as u32,
            self.image[1] as u32,
            self.origin[0].to_bits(),
            self.origin[1].to_bits(),
            self.origin[2].to_bits(),
            self.voxel_size.to_bits(),
            self.stride.to_bits(),
        ];
        Launch::new("lift.wgsl", "main", &params)
            .bind(Bind::Input { input: 0, part: 0 })
            .bind(Bind::Input { input: 1, part: 0 })
            .bind(Bind::Output { output: 0, part: 0 })
            .bind(Bind::Output { output: 1, part: 0 })
            .threads((gx * gy * gz) as u64)
    }
}
