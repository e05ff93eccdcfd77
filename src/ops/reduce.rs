//! Reductions over the channel axis (axis 0) of `[C, ...]`: LayerNorm, softmax and
//! argmax, one thread per spatial position.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{const_f32, DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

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

/// The uniform of softmax.wgsl and argmax.wgsl: channels, positions.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ChannelParams {
    c: u32,
    s: u32,
}

/// One thread per position of `x`: the launch of the channel reductions.
fn channel_launch(shader: &'static str, x: &[usize]) -> Launch {
    let s: usize = x[1..].iter().product();
    let params = ChannelParams {
        c: x[0] as u32,
        s: s as u32,
    };
    Launch::new(shader, "main", &params)
        .inputs(0..1)
        .outputs(0..1)
        .threads(s as u64)
}

/// LayerNorm over channels: biased variance, `eps` inside the square root.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub eps: f32,
}

/// The uniform of layernorm.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NormParams {
    c: u32,
    s: u32,
    eps: f32,
}

impl OpKernel for LayerNorm {
    fn name(&self) -> &'static str {
        "layernorm"
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let x = ins[0].0;
        let (c, _) = channel_shape(x)?;
        if self.weight.len() != c || self.bias.len() != c {
            return op_err(format!(
                "layernorm has {} weights and {} biases for {c} channels",
                self.weight.len(),
                self.bias.len()
            ));
        }
        Ok(vec![(x.to_vec(), DType::F32)])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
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
        vec![HostTensor::f32(&x.shape, y)]
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let x = &ins[0].shape;
        let s: usize = x[1..].iter().product();
        let params = NormParams {
            c: x[0] as u32,
            s: s as u32,
            eps: self.eps,
        };
        Ok(vec![Launch::new("layernorm.wgsl", "main", &params)
            .inputs(0..1)
            .bind(const_f32(&self.weight))
            .bind(const_f32(&self.bias))
            .outputs(0..1)
            .threads(s as u64)])
    }
}

/// Softmax over the channels; f16 storage keeps the input's dtype.
#[derive(Clone, Copy, Debug)]
pub struct Softmax;

impl OpKernel for Softmax {
    fn name(&self) -> &'static str {
        "softmax"
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        channel_shape(ins[0].0)?;
        Ok(vec![(ins[0].0.to_vec(), ins[0].1)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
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
        vec![HostTensor::f32(&x.shape, y)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        Ok(vec![channel_launch("softmax.wgsl", &ins[0].shape)])
    }
}

/// Index of the largest channel, u32; ties (and NaNs) keep the lower index.
#[derive(Clone, Copy, Debug)]
pub struct Argmax;

impl OpKernel for Argmax {
    fn name(&self) -> &'static str {
        "argmax"
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (_, rest) = channel_shape(ins[0].0)?;
        Ok(vec![(rest, DType::U32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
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
        vec![HostTensor::u32(&x.shape[1..], labels)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        Ok(vec![channel_launch("argmax.wgsl", &ins[0].shape)])
    }
}
