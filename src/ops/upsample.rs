//! Trilinear upsampling of `[C, X, Y, Z]` by an integer factor, align_corners=False,
//! exactly as PyTorch's `F.interpolate(mode="trilinear", scale_factor=u)`:
//! source coordinate `(dst + 0.5) / u - 0.5`, clamped below at 0, neighbours clamped
//! at the last index.

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

pub fn out_shape(x: &[usize], factor: usize) -> Result<Vec<usize>, OpError> {
    if x.len() != 4 || factor == 0 {
        return op_err(format!(
            "trilinear upsample x{factor} takes [C, X, Y, Z], got {x:?}"
        ));
    }
    Ok(vec![x[0], x[1] * factor, x[2] * factor, x[3] * factor])
}

/// Source index pair and weight of the upper one, along one axis.
pub fn source(dst: usize, factor: usize, n: usize) -> (usize, usize, f32) {
    let s = ((dst as f32 + 0.5) / factor as f32 - 0.5).max(0.0);
    let i0 = (s.floor() as usize).min(n - 1);
    let i1 = (i0 + 1).min(n - 1);
    (i0, i1, s - i0 as f32)
}

pub fn trilinear_cpu(x: &HostTensor, u: usize) -> HostTensor {
    let s = out_shape(&x.shape, u).expect("checked");
    let (c, nx, ny, nz) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let xv = x.as_f32();
    let mut y = Vec::with_capacity(s.iter().product());
    let at = |ch: usize, i: usize, j: usize, k: usize| xv[((ch * nx + i) * ny + j) * nz + k];
    for ch in 0..c {
        for a in 0..s[1] {
            let (x0, x1, lx) = source(a, u, nx);
            for b in 0..s[2] {
                let (y0, y1, ly) = source(b, u, ny);
                for d in 0..s[3] {
                    let (z0, z1, lz) = source(d, u, nz);
                    let lerp = |p: f32, q: f32, l: f32| p * (1.0 - l) + q * l;
                    let v00 = lerp(at(ch, x0, y0, z0), at(ch, x0, y0, z1), lz);
                    let v01 = lerp(at(ch, x0, y1, z0), at(ch, x0, y1, z1), lz);
                    let v10 = lerp(at(ch, x1, y0, z0), at(ch, x1, y0, z1), lz);
                    let v11 = lerp(at(ch, x1, y1, z0), at(ch, x1, y1, z1), lz);
                    y.push(lerp(lerp(v00, v01, ly), lerp(v10, v11, ly), lx));
                }
            }
        }
    }
    HostTensor::f32(&s, y)
}

pub fn launch(x: &[usize], factor: usize) -> Launch {
    let n: usize = x.iter().product::<usize>() * factor.pow(3);
    Launch::new(
        "upsample3d.wgsl",
        "main",
        &[
            x[0] as u32,
            x[1] as u32,
            x[2] as u32,
            x[3] as u32,
            factor as u32,
        ],
    )
    .bind(Bind::Input { input: 0, part: 0 })
    .bind(Bind::Output { output: 0, part: 0 })
    .threads(n as u64)
}
