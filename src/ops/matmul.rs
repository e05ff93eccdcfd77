//! Matrix products: `MatMul` of two tensors and `Linear` with constant weights.
//!
//! Both run the same register-blocked kernel: each thread computes a 4 x 4 block of
//! the output. When K and N are multiples of 4 the kernel reads vec4s
//! (shaders/matmul_vec4.wgsl), otherwise scalars with clamped indices
//! (shaders/matmul.wgsl). Rows of A and C may be split into parts (large tensors);
//! the op launches once per overlap of an A part and a C part.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::contract::{InputMeta, Launches, OpKernel, OutputMeta};
use super::fast;
use super::launch::{unused, Bind, DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// `C[M, N] = A[M, K] B[K, N]` of two tensors.
#[derive(Clone, Copy, Debug)]
pub struct MatMul;

/// The uniform of matmul.wgsl and matmul_vec4.wgsl: the rows of this launch, their
/// offsets into the A and C parts, the epilogue switches.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    m: u32,
    k: u32,
    n: u32,
    a_row0: u32,
    c_row0: u32,
    has_bias: u32,
    relu: u32,
}

impl OpKernel for MatMul {
    fn name(&self) -> &'static str {
        "matmul"
    }
    fn arity(&self) -> usize {
        2
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (a, b) = (ins[0].0, ins[1].0);
        if a.len() != 2 || b.len() != 2 || a[1] != b[0] {
            return op_err(format!("matmul needs [M, K] x [K, N], got {a:?} x {b:?}"));
        }
        Ok(vec![(vec![a[0], b[1]], DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![matmul_cpu(ins[0], ins[1], None, false)]
    }
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![fast::matmul(ins[0], ins[1], None, false)]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (a, b) = (&ins[0], &ins[1]);
        if !b.is_single() {
            return op_err(format!(
                "matmul: B of shape {:?} exceeds the largest storage binding",
                b.shape
            ));
        }
        Ok(launches(
            a,
            &outs[0],
            a.shape[1],
            b.shape[1],
            Bind::Input { input: 1, part: 0 },
            None,
            false,
        ))
    }
    fn flops(&self, ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        2 * (outs[0].iter().product::<usize>() * ins[0][1]) as u64
    }
    fn splits(&self) -> bool {
        true
    }
}

/// CPU reference: C = A B (+ bias), then ReLU if asked.
pub fn matmul_cpu(a: &HostTensor, b: &HostTensor, bias: Option<&[f32]>, relu: bool) -> HostTensor {
    let (m, k, n) = (a.shape[0], a.shape[1], b.shape[1]);
    let (av, bv) = (a.as_f32(), b.as_f32());
    let mut c = vec![0.0f32; m * n];
    for i in 0..m {
        let row = &mut c[i * n..(i + 1) * n];
        for kk in 0..k {
            let aik = av[i * k + kk];
            let brow = &bv[kk * n..(kk + 1) * n];
            for (cv, &bvv) in row.iter_mut().zip(brow) {
                *cv += aik * bvv;
            }
        }
        if let Some(bias) = bias {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
        if relu {
            row.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
    HostTensor::f32(&[m, n], c)
}

/// Launches for C = A B (+ bias) with B (and bias) given as bindings.
fn launches(
    a: &TensorDesc,
    c: &TensorDesc,
    k: usize,
    n: usize,
    b: Bind,
    bias: Option<Bind>,
    relu: bool,
) -> Vec<Launch> {
    let vec4 = k.is_multiple_of(4) && n.is_multiple_of(4);
    let shader = if vec4 {
        "matmul_vec4.wgsl"
    } else {
        "matmul.wgsl"
    };
    let mut out = Vec::new();
    for (pa, ra) in a.parts.iter().enumerate() {
        for (pc, rc) in c.parts.iter().enumerate() {
            let (r0, r1) = (ra.start.max(rc.start), ra.end.min(rc.end));
            if r0 >= r1 {
                continue;
            }
            let m = (r1 - r0) as u32;
            let params = Params {
                m,
                k: k as u32,
                n: n as u32,
                a_row0: (r0 - ra.start) as u32,
                c_row0: (r0 - rc.start) as u32,
                has_bias: bias.is_some() as u32,
                relu: relu as u32,
            };
            let threads = m.div_ceil(4) as u64 * (n as u64).div_ceil(4);
            let bias_bind = bias.clone().unwrap_or_else(unused);
            out.push(
                Launch::new(shader, "main", &params)
                    .bind(Bind::Input { input: 0, part: pa })
                    .bind(b.clone())
                    .bind(bias_bind)
                    .bind(Bind::Output {
                        output: 0,
                        part: pc,
                    })
                    .threads(threads),
            );
        }
    }
    out
}

/// `y = x W^T + b` with W in PyTorch layout `[O, I]`; x is `[M, I]`.
#[derive(Clone, Debug)]
pub struct Linear {
    pub weight: Arc<HostTensor>,
    pub bias: Option<Vec<f32>>,
    pub relu: bool,
}

impl Linear {
    pub fn in_features(&self) -> usize {
        self.weight.shape[1]
    }
    pub fn out_features(&self) -> usize {
        self.weight.shape[0]
    }

    /// W^T as `[I, O]`, the B operand of the matmul kernel.
    pub fn weight_t(&self) -> HostTensor {
        let (o, i) = (self.out_features(), self.in_features());
        let w = self.weight.as_f32();
        let mut t = vec![0.0f32; o * i];
        for r in 0..o {
            for c in 0..i {
                t[c * o + r] = w[r * i + c];
            }
        }
        HostTensor::f32(&[i, o], t)
    }
}

impl OpKernel for Linear {
    fn name(&self) -> &'static str {
        "linear"
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let x = ins[0].0;
        if self.weight.shape.len() != 2 {
            return op_err(format!(
                "linear weight must be [O, I], got {:?}",
                self.weight.shape
            ));
        }
        if let Some(b) = &self.bias {
            if b.len() != self.out_features() {
                return op_err(format!(
                    "linear bias has {} values for {} outputs",
                    b.len(),
                    self.out_features()
                ));
            }
        }
        if x.len() != 2 || x[1] != self.in_features() {
            return op_err(format!(
                "linear takes [M, {}], got {x:?}",
                self.in_features()
            ));
        }
        Ok(vec![(vec![x[0], self.out_features()], DType::F32)])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![matmul_cpu(
            ins[0],
            &self.weight_t(),
            self.bias.as_deref(),
            self.relu,
        )]
    }

    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![fast::linear(
            ins[0],
            &self.weight,
            self.bias.as_deref(),
            self.relu,
        )]
    }

    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (x, y) = (&ins[0], &outs[0]);
        let wt = self.weight_t();
        let b = Bind::Const(Arc::new(wt.to_bytes()));
        let bias = self
            .bias
            .as_ref()
            .map(|v| Bind::Const(Arc::new(bytemuck::cast_slice(v).to_vec())));
        Ok(launches(
            x,
            y,
            self.in_features(),
            self.out_features(),
            b,
            bias,
            self.relu,
        ))
    }

    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        2 * (outs[0].iter().product::<usize>() * self.in_features()) as u64
    }

    fn splits(&self) -> bool {
        true
    }
}
