//! The op contract: what every operator states about itself, once, in one trait.
//!
//! An op is a small type (`TopK { k }`, `Upsample3d { factor, residual }`, `Conv { .. }`) that
//! implements [`OpKernel`]; [`super::Op`] holds one behind an `Arc` and is the single
//! place that dispatches to it. The checks every op shares — the number of inputs, the
//! f32 / f16 dtype of its float inputs, and refusing tensors split into row parts when
//! the op cannot take them — live in `Op`, not in the ops.

use std::fmt::Debug;

use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::OpError;
use crate::tensor::{DType, HostTensor};

/// An input as shape inference sees it: its shape and dtype.
pub type InputMeta<'a> = (&'a [usize], DType);
/// An output's shape and dtype.
pub type OutputMeta = (Vec<usize>, DType);
/// An op's GPU launches, or why it cannot run on the device.
pub type Launches = Result<Vec<Launch>, OpError>;

/// The dtypes an op accepts for one input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputDtype {
    /// f32 only: the graph builder widens an f16 value through a cast first.
    F32,
    /// f32, or f16 storage (the kernel loads f16 and computes in f32).
    F32OrF16,
    /// Checked by the op itself in [`OpKernel::infer`] (u32 indices, packed pixels,
    /// the stereo volumes).
    Own,
}

/// Everything the graph, both executors and the profiler need from an operator.
///
/// Shape rule, CPU reference and GPU launches describe the same computation: the
/// reference is the test oracle and the cpu backend, the launches are pure
/// descriptions ([`Launch`]) the GPU executor resolves once and replays.
pub trait OpKernel: Debug + Send + Sync + 'static {
    /// Short name of the op, for profiles and errors ("conv3d", "topk", ...).
    fn name(&self) -> &'static str;

    /// Number of inputs.
    fn arity(&self) -> usize {
        1
    }

    /// Which dtypes input `i` may have (`i < arity()`).
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32
    }

    /// Output shapes and dtypes from the input shapes and dtypes, which have passed
    /// the arity and [`InputDtype`] checks.
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError>;

    /// The plain CPU reference on f32 (widened) inputs: the test oracle.
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor>;

    /// The cpu backend's implementation; the reference unless the op has a faster one
    /// (which tests/fast_cpu.rs checks against it).
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.cpu(ins)
    }

    /// The kernel launches on the GPU, in order.
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], caps: DeviceCaps) -> Launches;

    /// Floating-point operations of one run, for GFLOP/s figures (multiply-add = 2);
    /// by default one per element of the first output.
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        outs[0].iter().product::<usize>() as u64
    }

    /// `Some((o, i))` if the GPU launches can write output `o` over input `i` (same
    /// shape and dtype), each element read before it is overwritten and by the thread
    /// that overwrites it. The planner then stores them in one buffer when nothing
    /// reads input `i` after this node (and marks the output's
    /// [`TensorDesc::over_input`]), which saves the output's memory.
    fn in_place(&self, _ins: &[InputMeta]) -> Option<(usize, usize)> {
        None
    }

    /// Whether the launches handle tensors stored as several row parts (tensors larger
    /// than the device's largest storage binding). Ops that do check the parts they
    /// cannot take themselves; for the others the dispatcher refuses any split tensor.
    fn splits(&self) -> bool {
        false
    }
}
