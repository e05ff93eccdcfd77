//! Gaussian properties from the MLP_GS output (SPEC §4.4): mean = anchor centre +
//! tanh(o) (feature voxel units), scale = s_max sigmoid(s), rotation = r / max(|r|,
//! 1e-12) as (w, x, y, z), opacity = sigmoid(a).
//!
//! Output rows are `[mean(3), scale(3), rotation(4), opacity(1)]`, the layout the
//! splatting kernel reads.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// Values per Gaussian, in MLP_GS output order and in the parameter rows.
pub const GAUSSIAN_LEN: usize = 11;

#[derive(Clone, Copy, Debug)]
pub struct GaussianParams {
    pub grid: [usize; 3],
    pub scale_max: f32,
}

/// The uniform of gaussian.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    k: u32,
    gy: u32,
    gz: u32,
    scale_max: f32,
}

/// tanh that saturates instead of overflowing (as in shaders/gaussian.wgsl).
fn stable_tanh(v: f32) -> f32 {
    let e = (-2.0 * v.abs()).exp();
    v.signum() * (1.0 - e) / (1.0 + e)
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

impl OpKernel for GaussianParams {
    fn name(&self) -> &'static str {
        "gaussians"
    }
    fn arity(&self) -> usize {
        2
    }
    fn input_dtype(&self, i: usize) -> InputDtype {
        [InputDtype::F32, InputDtype::Own][i]
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        if ins[1].1 != DType::U32 {
            return op_err("gaussian params take u32 anchor indices");
        }
        let (raw, anchors) = (ins[0].0, ins[1].0);
        if raw.len() != 2 || raw[1] != GAUSSIAN_LEN || anchors != [raw[0]] {
            return op_err(format!(
                "gaussian params take [K, 11] and [K], got {raw:?} and {anchors:?}"
            ));
        }
        Ok(vec![(vec![raw[0], GAUSSIAN_LEN], DType::F32)])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let (raw, anchors) = (ins[0], ins[1]);
        let [_, gy, gz] = self.grid;
        let (g, idx) = (raw.as_f32(), anchors.as_u32());
        let mut out = Vec::with_capacity(g.len());
        for (k, &a) in idx.iter().enumerate() {
            let r = &g[k * GAUSSIAN_LEN..(k + 1) * GAUSSIAN_LEN];
            let a = a as usize;
            let centre = [
                (a / (gy * gz)) as f32 + 0.5,
                ((a / gz) % gy) as f32 + 0.5,
                (a % gz) as f32 + 0.5,
            ];
            for d in 0..3 {
                out.push(centre[d] + stable_tanh(r[d]));
            }
            for d in 0..3 {
                out.push(self.scale_max * sigmoid(r[3 + d]));
            }
            let q = &r[6..10];
            let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
                .sqrt()
                .max(1e-12);
            out.extend(q.iter().map(|v| v / norm));
            out.push(sigmoid(r[10]));
        }
        vec![HostTensor::f32(&raw.shape, out)]
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let [_, gy, gz] = self.grid;
        let k = ins[0].shape[0];
        let params = Params {
            k: k as u32,
            gy: gy as u32,
            gz: gz as u32,
            scale_max: self.scale_max,
        };
        Ok(vec![Launch::new("gaussian.wgsl", "main", &params)
            .inputs(0..2)
            .outputs(0..1)
            .threads(k as u64)])
    }
}
