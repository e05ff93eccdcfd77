//! Elementwise maps: unary activations, binary add/mul, per-channel affine.
//! All three work part by part, so they handle tensors of any size.

use super::launch::{const_f32, Bind, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnaryOp {
    Relu,
    Sigmoid,
    Tanh,
    Exp,
}

impl UnaryOp {
    pub fn name(self) -> &'static str {
        match self {
            UnaryOp::Relu => "relu",
            UnaryOp::Sigmoid => "sigmoid",
            UnaryOp::Tanh => "tanh",
            UnaryOp::Exp => "exp",
        }
    }
    /// The `OP` override of shaders/unary.wgsl.
    fn code(self) -> f64 {
        match self {
            UnaryOp::Relu => 0.0,
            UnaryOp::Sigmoid => 1.0,
            UnaryOp::Tanh => 2.0,
            UnaryOp::Exp => 3.0,
        }
    }
    pub fn apply(self, v: f32) -> f32 {
        match self {
            UnaryOp::Relu => v.max(0.0),
            UnaryOp::Sigmoid => 1.0 / (1.0 + (-v).exp()),
            UnaryOp::Tanh => v.tanh(),
            UnaryOp::Exp => v.exp(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    Add,
    Mul,
}

impl BinaryOp {
    pub fn name(self) -> &'static str {
        match self {
            BinaryOp::Add => "add",
            BinaryOp::Mul => "mul",
        }
    }
    fn code(self) -> f64 {
        match self {
            BinaryOp::Add => 0.0,
            BinaryOp::Mul => 1.0,
        }
    }
    pub fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            BinaryOp::Add => a + b,
            BinaryOp::Mul => a * b,
        }
    }
}

pub fn unary_cpu(op: UnaryOp, x: &HostTensor) -> HostTensor {
    HostTensor::f32(&x.shape, x.as_f32().iter().map(|&v| op.apply(v)).collect())
}

pub fn binary_cpu(op: BinaryOp, a: &HostTensor, b: &HostTensor) -> HostTensor {
    let v = a
        .as_f32()
        .iter()
        .zip(b.as_f32())
        .map(|(&x, &y)| op.apply(x, y))
        .collect();
    HostTensor::f32(&a.shape, v)
}

fn part_len(t: &TensorDesc, p: usize) -> u32 {
    (t.parts[p].len() * t.row_len()) as u32
}

pub fn unary_launches(op: UnaryOp, x: &TensorDesc) -> Vec<Launch> {
    (0..x.parts.len())
        .map(|p| {
            let n = part_len(x, p);
            Launch::new("unary.wgsl", "main", &[n])
                .constant("OP", op.code())
                .bind(Bind::Input { input: 0, part: p })
                .bind(Bind::Output { output: 0, part: p })
                .threads(n as u64)
        })
        .collect()
}

pub fn binary_launches(op: BinaryOp, a: &TensorDesc) -> Vec<Launch> {
    (0..a.parts.len())
        .map(|p| {
            let n = part_len(a, p);
            Launch::new("binary.wgsl", "main", &[n])
                .constant("OP", op.code())
                .bind(Bind::Input { input: 0, part: p })
                .bind(Bind::Input { input: 1, part: p })
                .bind(Bind::Output { output: 0, part: p })
                .threads(n as u64)
        })
        .collect()
}

/// `y[c, ...] = x[c, ...] * scale[c] + shift[c]`, then ReLU if `relu`.
#[derive(Clone, Debug)]
pub struct ChannelAffine {
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
    pub relu: bool,
}

impl ChannelAffine {
    pub fn check(&self, shape: &[usize]) -> Result<(), OpError> {
        let c = shape.first().copied().unwrap_or(0);
        if self.scale.len() != c || self.shift.len() != c {
            return op_err(format!(
                "affine has {} scales and {} shifts for {c} channels",
                self.scale.len(),
                self.shift.len()
            ));
        }
        Ok(())
    }

    pub fn cpu(&self, x: &HostTensor) -> HostTensor {
        let inner = x.shape.iter().skip(1).product::<usize>().max(1);
        let v = x
            .as_f32()
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let c = i / inner;
                let y = v * self.scale[c] + self.shift[c];
                if self.relu {
                    y.max(0.0)
                } else {
                    y
                }
            })
            .collect();
        HostTensor::f32(&x.shape, v)
    }

    pub fn launches(&self, x: &TensorDesc) -> Vec<Launch> {
        let inner = x.row_len() as u32;
        x.parts
            .iter()
            .enumerate()
            .map(|(p, rows)| {
                let n = rows.len() as u32 * inner;
                Launch::new("affine.wgsl", "main", &[n, inner, self.relu as u32])
                    .bind(Bind::Input { input: 0, part: p })
                    .bind(const_f32(&self.scale[rows.clone()]))
                    .bind(const_f32(&self.shift[rows.clone()]))
                    .bind(Bind::Output { output: 0, part: p })
                    .threads(n as u64)
            })
            .collect()
    }
}
