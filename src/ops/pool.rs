//! Max pooling: 2D windows (the ResNet stem's 3x3/2 pad 1) and the max over one axis
//! (the TPV plane pools of SPEC §4.4).

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

/// 2D max pooling of `[C, H, W]` (padding counts as -inf); f16 storage keeps the
/// input's dtype.
#[derive(Clone, Copy, Debug)]
pub struct MaxPool2d {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

/// The uniform of maxpool2d.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PoolParams {
    c: u32,
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    k: u32,
    s: u32,
    p: u32,
}

impl MaxPool2d {
    fn out_shape(&self, x: &[usize]) -> Result<Vec<usize>, OpError> {
        if x.len() != 3 || self.stride == 0 || 2 * self.padding > self.kernel {
            return op_err(format!("maxpool2d {self:?} takes [C, H, W], got {x:?}"));
        }
        let o = |n: usize| -> Result<usize, OpError> {
            if n + 2 * self.padding < self.kernel {
                return op_err(format!("maxpool2d input {x:?} smaller than its window"));
            }
            Ok((n + 2 * self.padding - self.kernel) / self.stride + 1)
        };
        Ok(vec![x[0], o(x[1])?, o(x[2])?])
    }

    /// The pooled channels `channels` of `x`.
    /// Output channels `channels` into `y` (their values).
    fn channels(&self, x: &HostTensor, channels: std::ops::Range<usize>, y: &mut [f32]) {
        let s = self.out_shape(&x.shape).expect("checked");
        let (h, w) = (x.shape[1], x.shape[2]);
        let xv = x.as_f32();
        let mut out = y.iter_mut();
        for c in channels {
            for oy in 0..s[1] {
                for ox in 0..s[2] {
                    let mut m = f32::NEG_INFINITY;
                    for ky in 0..self.kernel {
                        for kx in 0..self.kernel {
                            let iy = (oy * self.stride + ky) as isize - self.padding as isize;
                            let ix = (ox * self.stride + kx) as isize - self.padding as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                m = m.max(xv[(c * h + iy as usize) * w + ix as usize]);
                            }
                        }
                    }
                    *out.next().expect("y holds the channels") = m;
                }
            }
        }
    }
}

impl OpKernel for MaxPool2d {
    fn name(&self) -> &'static str {
        "maxpool2d"
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        Ok(vec![(self.out_shape(ins[0].0)?, ins[0].1)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = self.out_shape(&ins[0].shape).expect("checked");
        let mut y = vec![0.0f32; s.iter().product()];
        self.channels(ins[0], 0..s[0], &mut y);
        vec![HostTensor::f32(&s, y)]
    }
    /// Channels over the threads.
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = self.out_shape(&ins[0].shape).expect("checked");
        let mut y = vec![0.0f32; s.iter().product()];
        super::fast::par_rows(&mut y, s[1] * s[2], |r, out| self.channels(ins[0], r, out));
        vec![HostTensor::f32(&s, y)]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (x, y) = (&ins[0].shape, &outs[0].shape);
        let params = PoolParams {
            c: x[0] as u32,
            h: x[1] as u32,
            w: x[2] as u32,
            oh: y[1] as u32,
            ow: y[2] as u32,
            k: self.kernel as u32,
            s: self.stride as u32,
            p: self.padding as u32,
        };
        Ok(vec![Launch::new("maxpool2d.wgsl", "main", &params)
            .inputs(0..1)
            .outputs(0..1)
            .threads(y.iter().product::<usize>() as u64)])
    }
}

/// `[outer, n, inner]` view of a tensor around `axis`.
fn around(shape: &[usize], axis: usize) -> (usize, usize, usize) {
    (
        shape[..axis].iter().product(),
        shape[axis],
        shape[axis + 1..].iter().product(),
    )
}

/// Max over one axis of a tensor (e.g. a TPV plane pool of `[C, X, Y, Z]`); f16
/// storage keeps the input's dtype.
#[derive(Clone, Copy, Debug)]
pub struct MaxAxis {
    pub axis: usize,
}

/// The uniform of max_axis.wgsl: the input as `[outer, n, inner]`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AxisParams {
    outer: u32,
    n: u32,
    inner: u32,
}

impl MaxAxis {
    fn out_shape(&self, x: &[usize]) -> Result<Vec<usize>, OpError> {
        let axis = self.axis;
        if axis >= x.len() || x[axis] == 0 {
            return op_err(format!("max over axis {axis} of a tensor of shape {x:?}"));
        }
        let mut s = x.to_vec();
        s.remove(axis);
        Ok(s)
    }

    /// The maxima of outer rows `outer` of `x`.
    /// Outer rows `outer` into `y` (their values).
    fn rows(&self, x: &HostTensor, outer: std::ops::Range<usize>, y: &mut [f32]) {
        let (_, n, inner) = around(&x.shape, self.axis);
        let xv = x.as_f32();
        y.fill(f32::NEG_INFINITY);
        for (i, o) in outer.enumerate() {
            for k in 0..n {
                let row = &xv[(o * n + k) * inner..(o * n + k + 1) * inner];
                for (m, &v) in y[i * inner..(i + 1) * inner].iter_mut().zip(row) {
                    *m = m.max(v);
                }
            }
        }
    }
}

impl OpKernel for MaxAxis {
    fn name(&self) -> &'static str {
        "max_axis"
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        Ok(vec![(self.out_shape(ins[0].0)?, ins[0].1)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = self.out_shape(&ins[0].shape).expect("checked");
        let (outer, _, inner) = around(&ins[0].shape, self.axis);
        let mut y = vec![0.0f32; outer * inner];
        self.rows(ins[0], 0..outer, &mut y);
        vec![HostTensor::f32(&s, y)]
    }
    /// Outer rows over the threads.
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = self.out_shape(&ins[0].shape).expect("checked");
        let (_, _, inner) = around(&ins[0].shape, self.axis);
        let mut y = vec![0.0f32; s.iter().product()];
        super::fast::par_rows(&mut y, inner, |r, out| self.rows(ins[0], r, out));
        vec![HostTensor::f32(&s, y)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (outer, n, inner) = around(&ins[0].shape, self.axis);
        let params = AxisParams {
            outer: outer as u32,
            n: n as u32,
            inner: inner as u32,
        };
        Ok(vec![Launch::new("max_axis.wgsl", "main", &params)
            .inputs(0..1)
            .outputs(0..1)
            .threads((outer * inner) as u64)])
    }
}
