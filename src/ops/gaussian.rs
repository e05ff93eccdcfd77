//! Gaussian properties from the MLP_GS output (SPEC §4.4): mean = anchor centre +
//! tanh(o) (feature voxel units), scale = s_max sigmoid(s), rotation = r / max(|r|,
//! 1e-12) as (w, x, y, z), opacity = sigmoid(a).
//!
//! Output rows are `[mean(3), scale(3), rotation(4), opacity(1)]`, the layout the
//! splatting kernel reads.

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

/// Values per Gaussian, in MLP_GS output order and in the parameter rows.
pub const GAUSSIAN_LEN: usize = 11;

#[derive(Clone, Copy, Debug)]
pub struct GaussianParams {
    pub grid: [usize; 3],
    pub scale_max: f32,
}

/// tanh that saturates instead of overflowing (as in shaders/gaussian.wgsl).
fn stable_tanh(v: f32) -> f32 {
    let e = (-2.0 * v.abs()).exp();
    v.signum() * (1.0 - e) / (1.0 + e)
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

impl GaussianParams {
    pub fn shape(&self, raw: &[usize], anchors: &[usize]) -> Result<Vec<usize>, OpError> {
        if raw.len() != 2 || raw[1] != GAUSSIAN_LEN || anchors != [raw[0]] {
            return op_err(format!(
                "gaussian params take [K, 11] and [K], got {raw:?} and {anchors:?}"
            ));
        }
        Ok(vec![raw[0], GAUSSIAN_LEN])
    }

    pub fn cpu(&self, raw: &HostTensor, anchors: &HostTensor) -> HostTensor {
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
        HostTensor::f32(&raw.shape, out)
    }

    pub fn launch(&self, k: usize) -> Launch {
        let [_, gy, gz] = self.grid;
        Launch::new(
            "gaussian.wgsl",
            "main",
            &[k as u32, gy as u32, gz as u32, self.scale_max.to_bits()],
        )
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(Bind::Input { input: 1, part: 0 })
        .bind(Bind::Output { output: 0, part: 0 })
        .threads(k as u64)
    }
}
