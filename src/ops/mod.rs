//! Operators: one module per family, each op a small type implementing [`OpKernel`]
//! (its shape rule, its plain Rust CPU reference — the test oracle and the `cpu`
//! backend — and its WGSL launches). [`Op`] holds any of them and is the one place
//! that dispatches, with the checks all ops share.

pub mod avx512;
pub mod cast;
pub mod contract;
pub mod conv;
pub mod elementwise;
pub mod fast;
pub mod gather;
pub mod gaussian;
pub mod head;
pub mod image;
pub mod launch;
pub mod lift;
pub mod matmul;
pub mod pool;
pub mod reduce;
pub mod sh;
pub mod stereo;
pub mod topk;
pub mod tpv;
pub mod upsample;
pub mod winograd;

use std::fmt;
use std::sync::Arc;

use thiserror::Error;

use crate::tensor::{DType, HostTensor};
pub use contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
pub use launch::{Bind, DeviceCaps, Launch, TensorDesc};

/// An operator's shape, dtype or size error.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{0}")]
pub struct OpError(pub String);

pub fn op_err<T>(msg: impl Into<String>) -> Result<T, OpError> {
    Err(OpError(msg.into()))
}

/// An operator of the graph: any [`OpKernel`], shared (cloning an `Op` clones an
/// `Arc`). Build one with `Op::new(TopK { k })` or pass the kernel where an
/// `impl Into<Op>` is taken (`Graph::add`).
#[derive(Clone)]
pub struct Op(Arc<dyn OpKernel>);

impl<K: OpKernel> From<K> for Op {
    fn from(kernel: K) -> Self {
        Op(Arc::new(kernel))
    }
}

impl fmt::Debug for Op {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl Op {
    pub fn new(kernel: impl OpKernel) -> Self {
        kernel.into()
    }

    /// The op itself.
    pub fn kernel(&self) -> &dyn OpKernel {
        &*self.0
    }

    /// Short name of the op, for profiles.
    pub fn kind(&self) -> &'static str {
        self.0.name()
    }

    /// Whether input `i` may be an f16 tensor (f16 storage; the op computes in f32).
    pub fn reads_f16(&self, i: usize) -> bool {
        self.0.input_dtype(i) == InputDtype::F32OrF16
    }

    /// Output shapes and dtypes from input shapes and dtypes: the arity and the float
    /// inputs' dtypes checked here, the rest by the op.
    pub fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let want = self.0.arity();
        if ins.len() != want {
            return op_err(format!(
                "{} takes {want} inputs, got {}",
                self.kind(),
                ins.len()
            ));
        }
        for (i, &(_, dtype)) in ins.iter().enumerate() {
            let ok = match self.0.input_dtype(i) {
                InputDtype::F32 => dtype == DType::F32,
                InputDtype::F32OrF16 => matches!(dtype, DType::F32 | DType::F16),
                InputDtype::Own => true,
            };
            if !ok {
                return op_err(format!(
                    "{} input {i} must be {}, got {dtype:?}",
                    self.kind(),
                    if self.reads_f16(i) {
                        "f32 or f16"
                    } else {
                        "f32"
                    },
                ));
            }
        }
        self.0.infer(ins)
    }

    /// Runs the CPU reference.
    pub fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.0.cpu(ins)
    }

    /// The cpu backend's implementation (the reference where the op has no fast path).
    pub fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.0.cpu_fast(ins)
    }

    /// The kernel launches of this op on the GPU; a split tensor is refused here for
    /// the ops that cannot take one.
    pub fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], caps: DeviceCaps) -> Launches {
        if !self.0.splits() {
            for (i, t) in ins.iter().chain(outs).enumerate() {
                if !t.is_single() {
                    return op_err(format!(
                        "{}: tensor {i} of shape {:?} exceeds the device's largest storage \
                         binding and this op cannot split it",
                        self.kind(),
                        t.shape
                    ));
                }
            }
        }
        self.0.launches(ins, outs, caps)
    }

    /// The output and input the op's GPU launches can share a buffer
    /// ([`OpKernel::in_place`]).
    pub fn in_place(&self, ins: &[InputMeta]) -> Option<(usize, usize)> {
        self.0.in_place(ins)
    }

    /// Floating-point operations of one run, for GFLOP/s figures (multiply-add = 2).
    pub fn flops(&self, ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        self.0.flops(ins, outs)
    }
}
