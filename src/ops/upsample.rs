//! Trilinear upsampling of `[C, X, Y, Z]` by an integer factor, align_corners=False,
//! exactly as PyTorch's `F.interpolate(mode="trilinear", scale_factor=u)`:
//! source coordinate `(dst + 0.5) / u - 0.5`, clamped below at 0, neighbours clamped
//! at the last index.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{Bind, DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

/// Trilinear upsampling of `[C, X, Y, Z]` by `factor`; f16 storage keeps the input's
/// dtype. With `residual`, a second input of the output's shape is added:
/// `y = up(x) + r`.
#[derive(Clone, Copy, Debug)]
pub struct Upsample3d {
    pub factor: usize,
    pub residual: bool,
}

impl Upsample3d {
    pub fn new(factor: usize) -> Self {
        Self {
            factor,
            residual: false,
        }
    }

    /// `y = up(x) + r`. The voxel branch's top-down path adds its lateral convolution
    /// `r` here rather than reading the upsampled tensor as the convolution's residual:
    /// on the GPU the sum is the same (`(acc + b) + up`, in the other order; the cpu
    /// backend's convolutions added `acc + (b + up)`, so its f32 results round
    /// differently now), but the full-resolution upsampled tensor is never stored, which
    /// saves one feature grid of device memory at the voxel branch's peak.
    pub fn adding(factor: usize) -> Self {
        Self {
            factor,
            residual: true,
        }
    }
}

/// The uniform of upsample3d.wgsl: the input's `[C, X, Y, Z]`, the factor, whether a
/// residual is added.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    shape: [u32; 4],
    factor: u32,
    residual: u32,
}

fn out_shape(x: &[usize], factor: usize) -> Result<Vec<usize>, OpError> {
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

/// Source taps along one axis: `(i0, i1, weight of i1)`, as [`source`] gives them.
pub type Taps = (usize, usize, f32);

/// The trilinear blend of the values `at(i, j, k)` at the taps along x, y and z (the
/// order of the sums the kernels use: z, then y, then x).
pub fn blend(at: impl Fn(usize, usize, usize) -> f32, x: Taps, y: Taps, z: Taps) -> f32 {
    let ((x0, x1, lx), (y0, y1, ly), (z0, z1, lz)) = (x, y, z);
    let lerp = |p: f32, q: f32, l: f32| p * (1.0 - l) + q * l;
    let v00 = lerp(at(x0, y0, z0), at(x0, y0, z1), lz);
    let v01 = lerp(at(x0, y1, z0), at(x0, y1, z1), lz);
    let v10 = lerp(at(x1, y0, z0), at(x1, y0, z1), lz);
    let v11 = lerp(at(x1, y1, z0), at(x1, y1, z1), lz);
    lerp(lerp(v00, v01, ly), lerp(v10, v11, ly), lx)
}

/// The upsampled channels `channels` of `x`, `[channels.len(), X u, Y u, Z u]`.
fn trilinear_cpu(x: &HostTensor, u: usize, channels: std::ops::Range<usize>) -> Vec<f32> {
    let s = out_shape(&x.shape, u).expect("checked");
    let (nx, ny, nz) = (x.shape[1], x.shape[2], x.shape[3]);
    let xv = x.as_f32();
    let mut y = Vec::with_capacity(channels.len() * s[1..].iter().product::<usize>());
    for ch in channels {
        for a in 0..s[1] {
            let (x0, x1, lx) = source(a, u, nx);
            for b in 0..s[2] {
                let (y0, y1, ly) = source(b, u, ny);
                // The four source rows along z, then `blend`'s lerps (z, y, x).
                let row = |i: usize, j: usize| &xv[((ch * nx + i) * ny + j) * nz..][..nz];
                let (r00, r01, r10, r11) = (row(x0, y0), row(x0, y1), row(x1, y0), row(x1, y1));
                let lerp = |p: f32, q: f32, l: f32| p * (1.0 - l) + q * l;
                for d in 0..s[3] {
                    let (z0, z1, lz) = source(d, u, nz);
                    let v00 = lerp(r00[z0], r00[z1], lz);
                    let v01 = lerp(r01[z0], r01[z1], lz);
                    let v10 = lerp(r10[z0], r10[z1], lz);
                    let v11 = lerp(r11[z0], r11[z1], lz);
                    y.push(lerp(lerp(v00, v01, ly), lerp(v10, v11, ly), lx));
                }
            }
        }
    }
    y
}

/// [`trilinear_cpu`]'s values for `channels`, written into `out`, with each axis's taps
/// computed once (the same taps and sums, so the same bits).
fn trilinear_into(x: &HostTensor, u: usize, channels: std::ops::Range<usize>, out: &mut [f32]) {
    let s = out_shape(&x.shape, u).expect("checked");
    let (nx, ny, nz) = (x.shape[1], x.shape[2], x.shape[3]);
    let xv = x.as_f32();
    let taps =
        |n_out: usize, n: usize| -> Vec<Taps> { (0..n_out).map(|d| source(d, u, n)).collect() };
    let (tx, ty, tz) = (taps(s[1], nx), taps(s[2], ny), taps(s[3], nz));
    let lerp = |p: f32, q: f32, l: f32| p * (1.0 - l) + q * l;
    let mut rows = out.chunks_exact_mut(s[3]);
    for ch in channels {
        for &(x0, x1, lx) in &tx {
            for &(y0, y1, ly) in &ty {
                let row = |i: usize, j: usize| &xv[((ch * nx + i) * ny + j) * nz..][..nz];
                let (r00, r01, r10, r11) = (row(x0, y0), row(x0, y1), row(x1, y0), row(x1, y1));
                let y = rows.next().expect("out holds the channels");
                for (v, &(z0, z1, lz)) in y.iter_mut().zip(&tz) {
                    let v00 = lerp(r00[z0], r00[z1], lz);
                    let v01 = lerp(r01[z0], r01[z1], lz);
                    let v10 = lerp(r10[z0], r10[z1], lz);
                    let v11 = lerp(r11[z0], r11[z1], lz);
                    *v = lerp(lerp(v00, v01, ly), lerp(v10, v11, ly), lx);
                }
            }
        }
    }
}

/// `y += r` elementwise (the residual after the blend, as the kernel adds it).
fn add_residual(y: &mut [f32], r: &[f32]) {
    for (v, &r) in y.iter_mut().zip(r) {
        *v += r;
    }
}

impl OpKernel for Upsample3d {
    fn name(&self) -> &'static str {
        "upsample3d"
    }
    fn arity(&self) -> usize {
        1 + self.residual as usize
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let s = out_shape(ins[0].0, self.factor)?;
        if self.residual && ins[1].0 != s.as_slice() {
            return op_err(format!(
                "the residual of an upsample to {s:?} has shape {:?}",
                ins[1].0
            ));
        }
        Ok(vec![(s, ins[0].1)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = out_shape(&ins[0].shape, self.factor).expect("checked");
        let mut y = trilinear_cpu(ins[0], self.factor, 0..s[0]);
        if self.residual {
            add_residual(&mut y, ins[1].as_f32());
        }
        vec![HostTensor::f32(&s, y)]
    }
    /// Channels over the threads.
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = out_shape(&ins[0].shape, self.factor).expect("checked");
        let plane = s[1] * s[2] * s[3];
        let mut y = vec![0.0f32; s.iter().product()];
        super::fast::par_rows(&mut y, plane, |r, out| {
            let start = r.start * plane;
            trilinear_into(ins[0], self.factor, r, out);
            if self.residual {
                add_residual(out, &ins[1].as_f32()[start..start + out.len()]);
            }
        });
        vec![HostTensor::f32(&s, y)]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        let params = Params {
            shape: ins[0].dims(),
            factor: self.factor as u32,
            residual: self.residual as u32,
        };
        let residual = Bind::input_or_unused(self.residual, 1, 0);
        Ok(vec![Launch::new("upsample3d.wgsl", "main", &params)
            .inputs(0..1)
            .outputs(0..1)
            .bind(residual)
            .threads(outs[0].numel() as u64)])
    }
}
