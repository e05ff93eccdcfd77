//! f32 <-> f16 conversion (f16 storage). f16 tensors live on the device as WGSL f16
//! arrays: pairs in 32-bit words, element 2i in the low half.

use bytemuck::{Pod, Zeroable};
use half::f16;

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor, TensorData};

/// Converts a tensor to `to` (f32 from f16, or f16 from f32).
#[derive(Clone, Copy, Debug)]
pub struct Cast {
    pub to: DType,
}

/// The uniform of the one-thread-per-element kernels (cast, unary, binary).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub struct Count {
    pub n: u32,
}

pub fn out_dtype(from: DType, to: DType) -> Result<DType, OpError> {
    match (from, to) {
        (DType::F32, DType::F16) | (DType::F16, DType::F32) => Ok(to),
        _ => op_err(format!("cast from {from:?} to {to:?} is not supported")),
    }
}

/// `x` as `to`; a tensor already of dtype `to` is copied (the cpu executor hands the
/// references f16 inputs widened to f32).
pub fn cast_cpu(x: &HostTensor, to: DType) -> HostTensor {
    match (&x.data, to) {
        (TensorData::F32(v), DType::F16) => {
            HostTensor::f16(&x.shape, v.iter().map(|&a| f16::from_f32(a)).collect())
        }
        (TensorData::F16(v), DType::F32) => {
            HostTensor::f32(&x.shape, v.iter().map(|a| a.to_f32()).collect())
        }
        (data, to)
            if x.dtype() == to && matches!(data, TensorData::F32(_) | TensorData::F16(_)) =>
        {
            x.clone()
        }
        _ => panic!("cast checked by the graph"),
    }
}

impl OpKernel for Cast {
    fn name(&self) -> &'static str {
        "cast"
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (shape, from) = ins[0];
        Ok(vec![(shape.to_vec(), out_dtype(from, self.to)?)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![cast_cpu(ins[0], self.to)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let n = ins[0].numel();
        Ok(vec![Launch::new(
            "cast.wgsl",
            "main",
            &Count { n: n as u32 },
        )
        .inputs(0..1)
        .outputs(0..1)
        .threads(n as u64)])
    }
}
