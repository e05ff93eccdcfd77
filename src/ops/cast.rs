//! f32 <-> f16 conversion (f16 storage). f16 tensors live on the device as WGSL f16
//! arrays: pairs in 32-bit words, element 2i in the low half.

use half::f16;

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor, TensorData};

pub fn out_dtype(from: DType, to: DType) -> Result<DType, OpError> {
    match (from, to) {
        (DType::F32, DType::F16) | (DType::F16, DType::F32) => Ok(to),
        _ => op_err(format!("cast from {from:?} to {to:?} is not supported")),
    }
}

pub fn cast_cpu(x: &HostTensor, to: DType) -> HostTensor {
    match (&x.data, to) {
        (TensorData::F32(v), DType::F16) => {
            HostTensor::f16(&x.shape, v.iter().map(|&a| f16::from_f32(a)).collect())
        }
        (TensorData::F16(v), DType::F32) => {
            HostTensor::f32(&x.shape, v.iter().map(|a| a.to_f32()).collect())
        }
        _ => panic!("cast checked by the graph"),
    }
}

pub fn launch(n: usize) -> Launch {
    Launch::new("cast.wgsl", "main", &[n as u32])
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(Bind::Output { output: 0, part: 0 })
        .threads(n as u64)
}
