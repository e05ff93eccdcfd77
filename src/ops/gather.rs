//! Gather of columns by an index list, transposed: `out[k, r] = x[r, idx[k]]` with x
//! viewed as `[R, S]` (SPEC §4.4: `F_anc = F_fused[:, P_anc]^T`). Out-of-range
//! indices give 0.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::reduce::channel_shape;
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// Inputs: `x [R, ...]` (f32 or f16) and indices `[K]` (u32); output `[K, R]`.
#[derive(Clone, Copy, Debug)]
pub struct GatherColumns;

/// The uniform of gather.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    r: u32,
    s: u32,
    k: u32,
}

impl OpKernel for GatherColumns {
    fn name(&self) -> &'static str {
        "gather"
    }
    fn arity(&self) -> usize {
        2
    }
    fn input_dtype(&self, i: usize) -> InputDtype {
        [InputDtype::F32OrF16, InputDtype::Own][i]
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        if ins[1].1 != DType::U32 || ins[1].0.len() != 1 {
            return op_err("gather indices must be a 1-D u32 tensor");
        }
        let (r, _) = channel_shape(ins[0].0)?;
        Ok(vec![(vec![ins[1].0[0], r], DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let (x, idx) = (ins[0], ins[1]);
        let r = x.shape[0];
        let s: usize = x.shape[1..].iter().product();
        let xv = x.as_f32();
        let ids = idx.as_u32();
        let mut y = Vec::with_capacity(ids.len() * r);
        for &i in ids {
            for row in 0..r {
                y.push(if (i as usize) < s {
                    xv[row * s + i as usize]
                } else {
                    0.0
                });
            }
        }
        vec![HostTensor::f32(&[ids.len(), r], y)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (x, k) = (&ins[0].shape, ins[1].shape[0]);
        let params = Params {
            r: x[0] as u32,
            s: x[1..].iter().product::<usize>() as u32,
            k: k as u32,
        };
        Ok(vec![Launch::new("gather.wgsl", "main", &params)
            .inputs(0..2)
            .outputs(0..1)
            .threads((k * x[0]) as u64)])
    }
}
