//! Max pooling: 2D windows (the ResNet stem's 3x3/2 pad 1) and the max over one axis
//! (the TPV plane pools of SPEC §4.4).

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

#[derive(Clone, Copy, Debug)]
pub struct MaxPool2d {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl MaxPool2d {
    pub fn out_shape(&self, x: &[usize]) -> Result<Vec<usize>, OpError> {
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

    pub fn cpu(&self, x: &HostTensor) -> HostTensor {
        let s = self.out_shape(&x.shape).expect("checked");
        let (h, w) = (x.shape[1], x.shape[2]);
        let xv = x.as_f32();
        let mut y = Vec::with_capacity(s.iter().product());
        for c in 0..s[0] {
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
                    y.push(m);
                }
            }
        }
        HostTensor::f32(&s, y)
    }

    pub fn launch(&self, x: &[usize], y: &[usize]) -> Launch {
        let params = [
            x[0] as u32,
            x[1] as u32,
            x[2] as u32,
            y[1] as u32,
            y[2] as u32,
            self.kernel as u32,
            self.stride as u32,
            self.padding as u32,
        ];
        Launch::new("maxpool2d.wgsl", "main", &params)
            .bind(Bind::Input { input: 0, part: 0 })
            .bind(Bind::Output { output: 0, part: 0 })
            .threads(y.iter().product::<usize>() as u64)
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

pub fn max_axis_shape(x: &[usize], axis: usize) -> Result<Vec<usize>, OpError> {
    if axis >= x.len() || x[axis] == 0 {
        return op_err(format!("max over axis {axis} of a tensor of shape {x:?}"));
    }
    let mut s = x.to_vec();
    s.remove(axis);
    Ok(s)
}

pub fn max_axis_cpu(x: &HostTensor, axis: usize) -> HostTensor {
    let s = max_axis_shape(&x.shape, axis).expect("checked");
    let (outer, n, inner) = around(&x.shape, axis);
    let xv = x.as_f32();
    let mut y = vec![f32::NEG_INFINITY; outer * inner];
    for o in 0..outer {
        for k in 0..n {
            let row = &xv[(o * n + k) * inner..(o * n + k + 1) * inner];
            for (m, &v) in y[o * inner..(o + 1) * inner].iter_mut().zip(row) {
                *m = m.max(v);
            }
        }
    }
    HostTensor::f32(&s, y)
}

pub fn max_axis_launch(x: &[usize], axis: usize) -> Launch {
    let (outer, n, inner) = around(x, axis);
    Launch::new(
        "max_axis.wgsl",
        "main",
        &[outer as u32, n as u32, inner as u32],
    )
    .bind(Bind::Input { input: 0, part: 0 })
    .bind(Bind::Output { output: 0, part: 0 })
    .threads((outer * inner) as u64)
}
