//! Reductions over the channel axis (axis 0) of `[C, ...]`: LayerNorm, softmax and
//! argmax, one thread per spatial position.

use super::launch::{const_f32, f32_bits, Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

/// `(C, rest)` of a channel-first tensor.
pub fn channel_shape(x: &[usize]) -> Result<(usize, Vec<usize>), OpError> {
    match x.split_first() {
        Some((&c, rest)) if c > 0 => Ok((c, rest.to_vec())),
        _ => op_err(format!(
            "expected a channel-first tensor [C, ...], got {x:?}"
        )),
    }
}

fn spatial(x: &HostTensor) -> (usize, usize) {
    (x.shape[0], x.shape[1..].iter().product())
}

/// LayerNorm over channels: biased variance, `eps` inside the square root.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub eps: f32,
}

impl LayerNorm {
    pub fn check(&self, x: &[usize]) -> Result<(), OpError> {
        let (c, _) = channel_shape(x)?;
        if self.weight.len() != c || self.bias.len() != c {
            return op_err(format!(
                "layernorm has {} weights and {} biases for {c} channels",
                self.weight.len(),
                self.bias.len()
            ));
        }
        Ok(())
    }

    pub fn cpu(&self, x: &HostTensor) -> HostTensor {
        let (c, s) = spatial(x);
        let xv = x.as_f32();
        let mut y = vec![0.0f32; c * s];
        for p in 0..s {
            let mean = (0..c).map(|k| xv[k * s + p]).sum::<f32>() / c as f32;
            let var = (0..c).map(|k| (xv[k * s + p] - mean).powi(2)).sum::<f32>() / c as f32;
            let inv = 1.0 / (var + self.eps).sqrt();
            for k in 0..c {
                y[k * s + p] = (xv[k * s + p] - mean) * inv * self.weight[k] + self.bias[k];
            }
        }
        HostTensor::f32(&x.shape, y)
    }

    pub fn launch(&self, x: &[usize]) -> Launch {
        let s: usize = x[1..].iter().product();
        Launch::new(
            "layernorm.wgsl",
            "main",
            &[x[0] as u32, s as u32, f32_bits(self.eps)],
        )
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(const_f32(&self.weight))
        .bind(const_f32(&self.bias))
        .bind(Bind::Output { output: 0, part: 0 })
        .threads(s as u64)
    }
}

pub fn softmax_cpu(x: &HostTensor) -> HostTensor {
    let (c, s) = spatial(x);
    let xv = x.as_f32();
    let mut y = vec![0.0f32; c * s];
    for p in 0..s {
        let m = (0..c)
            .map(|k| xv[k * s + p])
            .fold(f32::NEG_INFINITY, f32::max);
        let sum: f32 = (0..c).map(|k| (xv[k * s + p] - m).exp()).sum();
        for k in 0..c {
            y[k * s + p] = (xv[k * s + p] - m).exp() / sum;
        }
    }
    HostTensor::f32(&x.shape, y)
}

/// Index of the largest channel; ties (and NaNs) keep the lower index.
pub fn argmax_cpu(x: &HostTensor) -> HostTensor {
    let (c, s) = spatial(x);
    let xv = x.as_f32();
    let labels = (0..s)
        .map(|p| {
            let mut best = 0;
            for k in 1..c {
                if xv[k * s + p] > xv[best * s + p] {
                    best = k;
                }
            }
            best as u32
        })
        .collect();
    HostTensor::u32(&x.shape[1..], labels)
}

/// `entry` is "softmax" or "argmax" of shaders/channel_reduce.wgsl.
pub fn channel_launch(entry: &'static str, x: &[usize]) -> Launch {
    let s: usize = x[1..].iter().product();
    let shader = if entry == "argmax" {
        "argmax.wgsl"
    } else {
        "softmax.wgsl"
    };
    Launch::new(shader, "main", &[x[0] as u32, s as u32])
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(Bind::Output { output: 0, part: 0 })
        .threads(s as u64)
}
