//! FLoSP-style lifting (SPEC §4.2): project every feature voxel centre into each
//! frame's image and sample its features bilinearly; average over the valid frames.
//! The numeric conventions are those of tools/reference (geometry.py): centres
//! `origin + (i + 0.5) * vs` in f32, `q = M[:, :3] p + M[:, 3]` in f32, valid when
//! `q.z > 0.1` and the pixel lies in the cropped image, sampling at feature pixel
//! `((u + 0.5) / 16 - 0.5, (v + 0.5) / 16 - 0.5)` with zero outside.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::fast::Columns;
use super::launch::{
    stage_rows, staging, Bind, DeviceCaps, Launch, ScratchTex, TensorDesc, STAGE_TEXELS,
};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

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

/// The uniform of lift.wgsl (which reads it as words, see common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    /// The features' `[T, C, Hf, Wf]`.
    features: [u32; 4],
    grid: [u32; 3],
    img_h: u32,
    img_w: u32,
    origin: [f32; 3],
    voxel_size: f32,
    stride: f32,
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

/// F_lift `[C, n]` and the FOV mask of a range of n voxels.
type LiftPart = (Vec<f32>, Vec<u32>);

impl Lift {
    /// F_lift `[C, voxels.len()]` and the FOV mask of the voxels `voxels`.
    fn voxels(&self, feats: &HostTensor, proj: &HostTensor, voxels: Range<usize>) -> LiftPart {
        let (t_n, c_n, hf, wf) = (
            feats.shape[0],
            feats.shape[1],
            feats.shape[2],
            feats.shape[3],
        );
        let [_, gy, gz] = self.grid;
        let v_n = voxels.len();
        let (f, pm) = (feats.as_f32(), proj.as_f32());
        let mut lifted = vec![0.0f32; c_n * v_n];
        let mut fov = vec![0u32; v_n];
        let mut acc = vec![0.0f32; c_n];
        for (v, g) in voxels.enumerate() {
            let voxel = [g / (gy * gz), (g / gz) % gy, g % gz];
            acc.fill(0.0);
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
        (lifted, fov)
    }

    /// [`Lift::voxels`] for the voxels `cols` of `outs` ([F_lift, the FOV mask as 0 / 1]),
    /// from the features channels-last (`[T, Hf, Wf, C]`): each tap's C values are one
    /// contiguous run. The same taps and the same sums per channel, in the same order.
    fn voxels_into(
        &self,
        feats_last: &[f32],
        shape: &[usize],
        proj: &HostTensor,
        cols: Range<usize>,
        outs: [Columns<'_>; 2],
    ) {
        let [mut lifted, mut fov] = outs;
        let (t_n, c_n, hf, wf) = (shape[0], shape[1], shape[2], shape[3]);
        let [_, gy, gz] = self.grid;
        let pm = proj.as_f32();
        let mut acc = vec![0.0f32; c_n];
        let mut s = vec![0.0f32; c_n];
        let fov_row = fov.row(0);
        for (v, g) in cols.clone().enumerate() {
            let voxel = [g / (gy * gz), (g / gz) % gy, g % gz];
            acc.fill(0.0);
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
                    fov_row[v] = 1.0;
                }
                count += 1;
                s.fill(0.0);
                for &(idx, w, inside) in &taps {
                    if inside {
                        let at = &feats_last[(t * hf * wf + idx) * c_n..][..c_n];
                        for (sc, &value) in s.iter_mut().zip(at) {
                            *sc += value * w;
                        }
                    } else {
                        for sc in s.iter_mut() {
                            *sc += 0.0 * w;
                        }
                    }
                }
                for (a, &sc) in acc.iter_mut().zip(&s) {
                    *a += sc;
                }
            }
            if count > 0 {
                for (c, &a) in acc.iter().enumerate() {
                    lifted.row(c)[v] = a / count as f32;
                }
            }
        }
    }
}

impl OpKernel for Lift {
    fn name(&self) -> &'static str {
        "lift"
    }
    fn arity(&self) -> usize {
        2
    }
    fn input_dtype(&self, i: usize) -> InputDtype {
        [InputDtype::F32OrF16, InputDtype::F32][i]
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let ((feats, dtype), (proj, _)) = (ins[0], ins[1]);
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
        // F_lift is stored like the features.
        Ok(vec![
            (vec![feats[1], x, y, z], dtype),
            (vec![x, y, z], DType::U32),
        ])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let [gx, gy, gz] = self.grid;
        let (lifted, fov) = self.voxels(ins[0], ins[1], 0..gx * gy * gz);
        vec![
            HostTensor::f32(&[ins[0].shape[1], gx, gy, gz], lifted),
            HostTensor::u32(&[gx, gy, gz], fov),
        ]
    }
    /// Voxels over the threads.
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let [gx, gy, gz] = self.grid;
        let v_n = gx * gy * gz;
        let shape = &ins[0].shape;
        let (t_n, c_n, hw) = (shape[0], shape[1], shape[2] * shape[3]);
        // [T, C, Hf, Wf] -> [T, Hf, Wf, C].
        let f = ins[0].as_f32();
        let mut feats_last = vec![0.0f32; f.len()];
        for t in 0..t_n {
            for c in 0..c_n {
                for (i, &value) in f[(t * c_n + c) * hw..][..hw].iter().enumerate() {
                    feats_last[(t * hw + i) * c_n + c] = value;
                }
            }
        }
        let (mut lifted, mut fov) = (vec![0.0f32; c_n * v_n], vec![0.0f32; v_n]);
        super::fast::par_columns([&mut lifted, &mut fov], v_n, 1, |cols, outs| {
            self.voxels_into(&feats_last, shape, ins[1], cols, outs)
        });
        vec![
            HostTensor::f32(&[c_n, gx, gy, gz], lifted),
            HostTensor::u32(&[gx, gy, gz], fov.iter().map(|&m| m as u32).collect()),
        ]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let [gx, gy, gz] = self.grid;
        let params = Params {
            features: ins[0].dims(),
            grid: self.grid.map(|v| v as u32),
            img_h: self.image[0] as u32,
            img_w: self.image[1] as u32,
            origin: self.origin,
            voxel_size: self.voxel_size,
            stride: self.stride,
        };
        // The image features staged in the scratch texture when they fit (`full`'s five
        // frames of 128 x 24 x 77: 4.5 MiB), read by texel fetches (`TEX`).
        let n = ins[0].numel();
        let staged = (staging() && ins[0].is_single() && n <= 4 * STAGE_TEXELS)
            .then(|| stage_rows(0, 0, [1, n, n, 0]));
        let texels = staged.as_ref().map_or(0, |s| s.1);
        let lift = Launch::new("lift.wgsl", "main", &params)
            .inputs(0..2)
            .outputs(0..2)
            .bind(Bind::Scratch {
                tex: ScratchTex::First,
                texels,
                write: false,
            })
            .constant("TEX", staged.is_some() as u8 as f64)
            .threads((gx * gy * gz) as u64);
        Ok(staged.map(|s| s.0).into_iter().chain([lift]).collect())
    }
}
