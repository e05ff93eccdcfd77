//! Elementwise maps: unary activations, binary add/mul, per-channel affine.
//! All three work part by part, so they handle tensors of any size. The enums are
//! the ops themselves: `Op::new(UnaryOp::Relu)`.

use bytemuck::{Pod, Zeroable};

use super::cast::Count;
use super::contract::{InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{const_f32, Bind, DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnaryOp {
    Relu,
    Sigmoid,
    Tanh,
    Exp,
}

impl UnaryOp {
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

fn part_len(t: &TensorDesc, p: usize) -> u32 {
    (t.parts[p].len() * t.row_len()) as u32
}

/// One launch per part of the first input (all inputs and the output split alike),
/// binding part `p` of `inputs` inputs and of the output.
fn partwise(shader: &'static str, code: f64, inputs: usize, x: &TensorDesc) -> Vec<Launch> {
    (0..x.parts.len())
        .map(|p| {
            let n = part_len(x, p);
            let l = Launch::new(shader, "main", &Count { n }).constant("OP", code);
            (0..inputs)
                .fold(l, |l, input| l.bind(Bind::Input { input, part: p }))
                .bind(Bind::Output { output: 0, part: p })
                .threads(n as u64)
        })
        .collect()
}

impl OpKernel for UnaryOp {
    fn name(&self) -> &'static str {
        match self {
            UnaryOp::Relu => "relu",
            UnaryOp::Sigmoid => "sigmoid",
            UnaryOp::Tanh => "tanh",
            UnaryOp::Exp => "exp",
        }
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        Ok(vec![(ins[0].0.to_vec(), DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
        vec![HostTensor::f32(
            &x.shape,
            x.as_f32().iter().map(|&v| self.apply(v)).collect(),
        )]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        Ok(partwise("unary.wgsl", self.code(), 1, &ins[0]))
    }
    fn splits(&self) -> bool {
        true
    }
}

impl OpKernel for BinaryOp {
    fn name(&self) -> &'static str {
        match self {
            BinaryOp::Add => "add",
            BinaryOp::Mul => "mul",
        }
    }
    fn arity(&self) -> usize {
        2
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        if ins[0].0 != ins[1].0 {
            return op_err(format!(
                "{} needs equal shapes, got {:?} and {:?}",
                self.name(),
                ins[0].0,
                ins[1].0
            ));
        }
        Ok(vec![(ins[0].0.to_vec(), DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let (a, b) = (ins[0], ins[1]);
        let v = a
            .as_f32()
            .iter()
            .zip(b.as_f32())
            .map(|(&x, &y)| self.apply(x, y))
            .collect();
        vec![HostTensor::f32(&a.shape, v)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        Ok(partwise("binary.wgsl", self.code(), 2, &ins[0]))
    }
    fn splits(&self) -> bool {
        true
    }
}

/// `y[c, ...] = x[c, ...] * scale[c] + shift[c]`, then ReLU if `relu`.
#[derive(Clone, Debug)]
pub struct ChannelAffine {
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
    pub relu: bool,
}

/// The uniform of affine.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AffineParams {
    n: u32,
    inner: u32,
    relu: u32,
}

impl OpKernel for ChannelAffine {
    fn name(&self) -> &'static str {
        "affine"
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let shape = ins[0].0;
        let c = shape.first().copied().unwrap_or(0);
        if self.scale.len() != c || self.shift.len() != c {
            return op_err(format!(
                "affine has {} scales and {} shifts for {c} channels",
                self.scale.len(),
                self.shift.len()
            ));
        }
        Ok(vec![(shape.to_vec(), DType::F32)])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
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
        vec![HostTensor::f32(&x.shape, v)]
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let x = &ins[0];
        let inner = x.row_len() as u32;
        let params = |n| AffineParams {
            n,
            inner,
            relu: self.relu as u32,
        };
        Ok(x.parts
            .iter()
            .enumerate()
            .map(|(p, rows)| {
                let n = rows.len() as u32 * inner;
                Launch::new("affine.wgsl", "main", &params(n))
                    .bind(Bind::Input { input: 0, part: p })
                    .bind(const_f32(&self.scale[rows.clone()]))
                    .bind(const_f32(&self.shift[rows.clone()]))
                    .bind(Bind::Output { output: 0, part: p })
                    .threads(n as u64)
            })
            .collect())
    }

    fn splits(&self) -> bool {
        true
    }
}
