//! Gather of columns by an index list, transposed: `out[k, r] = x[r, idx[k]]` with x
//! viewed as `[R, S]` (SPEC §4.4: `F_anc = F_fused[:, P_anc]^T`).

use super::launch::{Bind, Launch};
use crate::tensor::HostTensor;

pub fn gather_columns_cpu(x: &HostTensor, idx: &HostTensor) -> HostTensor {
    let r = x.shape[0];
    let s: usize = x.shape[1..].iter().product();
    let xv = x.as_f32();
    let ids = idx.as_u32();
    let mut y = Vec::with_capacity(ids.len() * r);
    for &i in ids {
        for row in 0..r {
            y.push(if (i as usize) < s {
                xv[row * s + i as usize]
            } else {
                0.0
            });
        }
    }
    HostTensor::f32(&[ids.len(), r], y)
}

pub fn launch(x: &[usize], k: usize) -> Launch {
    let s: usize = x[1..].iter().product();
    Launch::new("gather.wgsl", "main", &[x[0] as u32, s as u32, k as u32])
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(Bind::Input { input: 1, part: 0 })
        .bind(Bind::Output { output: 0, part: 0 })
        .threads((k * x[0]) as u64)
}
