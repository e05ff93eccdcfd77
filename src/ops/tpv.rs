//! TPV aggregation, fusion and similarity (SPEC §4.4), one thread per voxel:
//! `F_tpv = w0 F_XY[:, x, y] + w1 F_YZ[:, y, z] + w2 F_ZX[:, x, z]`,
//! `F_fused = F_voxel + F_tpv`, `M_sim = cos(F_voxel, F_tpv)` (or the dot product).

use std::ops::Range;

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::fast::Columns;
use super::launch::{Bind, DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// Inputs: `w [3, X, Y, Z]`, `F_XY [C, X, Y]`, `F_YZ [C, Y, Z]`, `F_ZX [C, X, Z]`,
/// `F_voxel [C, X, Y, Z]`. Outputs: `F_fused [C, X, Y, Z]`, `M_sim [X, Y, Z]` and, with
/// `keep_tpv`, `F_tpv [C, X, Y, Z]`. Only the stage dumps read `F_tpv`; without it the
/// device holds one feature grid less at this node.
#[derive(Clone, Copy, Debug)]
pub struct TpvFuse {
    pub cosine: bool,
    pub keep_tpv: bool,
}

/// The uniform of tpv.wgsl (which reads it as words, see common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    /// F_voxel's `[C, X, Y, Z]`.
    shape: [u32; 4],
    cosine: u32,
    keep_tpv: u32,
}

impl TpvFuse {
    /// The voxels of x-planes `xs` into `[F_fused, M_sim, F_tpv]` (their columns for
    /// those voxels; F_tpv's only with `keep_tpv`): channel by channel, rows along z
    /// (each voxel's sums keep the channel order of the per-voxel definition).
    fn voxels(&self, ins: &[&HostTensor], xs: Range<usize>, outs: [Columns<'_>; 3]) {
        let [mut fused, mut sim, mut tpv] = outs;
        let fv = &ins[4].shape;
        let (c_n, x_n, y_n, z_n) = (fv[0], fv[1], fv[2], fv[3]);
        let v_n = x_n * y_n * z_n;
        let (w, xy, yz, zx, vox) = (
            ins[0].as_f32(),
            ins[1].as_f32(),
            ins[2].as_f32(),
            ins[3].as_f32(),
            ins[4].as_f32(),
        );
        let v0 = xs.start * y_n * z_n;
        let n = xs.len() * y_n * z_n;
        let (mut dot, mut na, mut nb) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
        for c in 0..c_n {
            let mut tpv_c = self.keep_tpv.then(|| tpv.row(c));
            let fused_c = fused.row(c);
            for x in xs.clone() {
                let zx_row = &zx[(c * x_n + x) * z_n..][..z_n];
                for y in 0..y_n {
                    let v = (x * y_n + y) * z_n;
                    let i = v - v0;
                    let (w0, w1, w2) = (
                        &w[v..v + z_n],
                        &w[v_n + v..v_n + v + z_n],
                        &w[2 * v_n + v..2 * v_n + v + z_n],
                    );
                    let p = xy[(c * x_n + x) * y_n + y];
                    let yz_row = &yz[(c * y_n + y) * z_n..][..z_n];
                    let a_row = &vox[c * v_n + v..c * v_n + v + z_n];
                    for z in 0..z_n {
                        let t = w0[z] * p + w1[z] * yz_row[z] + w2[z] * zx_row[z];
                        let a = a_row[z];
                        let k = i + z;
                        if let Some(tpv_c) = tpv_c.as_deref_mut() {
                            tpv_c[k] = t;
                        }
                        fused_c[k] = a + t;
                        dot[k] += a * t;
                        na[k] += a * a;
                        nb[k] += t * t;
                    }
                }
            }
        }
        for (i, s) in sim.row(0).iter_mut().enumerate() {
            *s = if self.cosine {
                dot[i] / (na[i].sqrt() * nb[i].sqrt()).max(1e-8)
            } else {
                dot[i]
            };
        }
    }

    /// The outputs, x-planes split over `workers` threads.
    fn run_cpu(&self, ins: &[&HostTensor], workers: usize) -> Vec<HostTensor> {
        let fv = &ins[4].shape;
        let (c_n, plane) = (fv[0], fv[2] * fv[3]);
        let v_n = fv[1] * plane;
        let (mut fused, mut sim, mut tpv) = (
            vec![0.0f32; c_n * v_n],
            vec![0.0f32; v_n],
            vec![0.0f32; if self.keep_tpv { c_n * v_n } else { 0 }],
        );
        super::fast::split_columns(
            [&mut fused, &mut sim, &mut tpv],
            v_n,
            plane,
            workers,
            |cols, outs| self.voxels(ins, cols.start / plane..cols.end / plane, outs),
        );
        let shape = [c_n, fv[1], fv[2], fv[3]];
        let mut outs = vec![
            HostTensor::f32(&shape, fused),
            HostTensor::f32(&fv[1..], sim),
        ];
        if self.keep_tpv {
            outs.push(HostTensor::f32(&shape, tpv));
        }
        outs
    }
}

impl OpKernel for TpvFuse {
    fn name(&self) -> &'static str {
        "tpv_fuse"
    }
    fn arity(&self) -> usize {
        5
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }

    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let s: Vec<&[usize]> = ins.iter().map(|(s, _)| *s).collect();
        let fv = s[4];
        if fv.len() != 4 {
            return op_err(format!("F_voxel must be [C, X, Y, Z], got {fv:?}"));
        }
        let (c, x, y, z) = (fv[0], fv[1], fv[2], fv[3]);
        let want: [&[usize]; 4] = [&[3, x, y, z], &[c, x, y], &[c, y, z], &[c, x, z]];
        for (i, w) in want.iter().enumerate() {
            if s[i] != *w {
                return op_err(format!(
                    "tpv input {i} has shape {:?}, expected {w:?}",
                    s[i]
                ));
            }
        }
        // F_fused and F_tpv are stored like F_voxel; M_sim is f32.
        let stored = ins[4].1;
        let mut outs = vec![(fv.to_vec(), stored), (vec![x, y, z], DType::F32)];
        if self.keep_tpv {
            outs.push((fv.to_vec(), stored));
        }
        Ok(outs)
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.run_cpu(ins, 1)
    }
    /// x-planes over the threads.
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.run_cpu(ins, super::fast::threads())
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let params = Params {
            shape: ins[4].dims(),
            cosine: self.cosine as u32,
            keep_tpv: self.keep_tpv as u32,
        };
        let tpv = Bind::output_or_unused(self.keep_tpv, 2, 0);
        Ok(vec![Launch::new("tpv.wgsl", "main", &params)
            .inputs(0..5)
            .bind(tpv)
            .outputs(0..2)
            .threads(ins[4].row_len() as u64)])
    }
}
