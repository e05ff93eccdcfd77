//! Host tensors: a shape, a dtype and the values, row-major (SPEC §3).

use half::f16;

/// Element types a tensor can hold, on the host and on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    /// Stored on the device as packed pairs in 32-bit words.
    F16,
    U32,
    I32,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F16 => 2,
            _ => 4,
        }
    }
}

/// The values of a host tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    F32(Vec<f32>),
    F16(Vec<f16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
}

/// A tensor in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: TensorData,
}

/// Number of elements of a shape (1 for a scalar shape `[]`).
pub fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

impl HostTensor {
    fn checked(shape: &[usize], len: usize) -> Vec<usize> {
        assert_eq!(
            numel(shape),
            len,
            "shape {shape:?} does not match {len} values"
        );
        shape.to_vec()
    }

    pub fn f32(shape: &[usize], values: Vec<f32>) -> Self {
        Self {
            shape: Self::checked(shape, values.len()),
            data: TensorData::F32(values),
        }
    }

    pub fn f16(shape: &[usize], values: Vec<f16>) -> Self {
        Self {
            shape: Self::checked(shape, values.len()),
            data: TensorData::F16(values),
        }
    }

    pub fn u32(shape: &[usize], values: Vec<u32>) -> Self {
        Self {
            shape: Self::checked(shape, values.len()),
            data: TensorData::U32(values),
        }
    }

    pub fn i32(shape: &[usize], values: Vec<i32>) -> Self {
        Self {
            shape: Self::checked(shape, values.len()),
            data: TensorData::I32(values),
        }
    }

    /// A tensor of zeros.
    pub fn zeros(shape: &[usize], dtype: DType) -> Self {
        let n = numel(shape);
        let data = match dtype {
            DType::F32 => TensorData::F32(vec![0.0; n]),
            DType::F16 => TensorData::F16(vec![f16::ZERO; n]),
            DType::U32 => TensorData::U32(vec![0; n]),
            DType::I32 => TensorData::I32(vec![0; n]),
        };
        Self {
            shape: shape.to_vec(),
            data,
        }
    }

    pub fn dtype(&self) -> DType {
        dtype_of(&self.data)
    }

    pub fn len(&self) -> usize {
        numel(&self.shape)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The f32 values; panics on another dtype (a graph bug, not user input).
    pub fn as_f32(&self) -> &[f32] {
        match &self.data {
            TensorData::F32(v) => v,
            other => panic!("expected an f32 tensor, got {:?}", dtype_of(other)),
        }
    }

    pub fn as_u32(&self) -> &[u32] {
        match &self.data {
            TensorData::U32(v) => v,
            other => panic!("expected a u32 tensor, got {:?}", dtype_of(other)),
        }
    }

    /// The raw little-endian bytes as the device stores them.
    pub fn to_bytes(&self) -> Vec<u8> {
        match &self.data {
            TensorData::F32(v) => bytemuck::cast_slice(v).to_vec(),
            TensorData::F16(v) => bytemuck::cast_slice(v).to_vec(),
            TensorData::U32(v) => bytemuck::cast_slice(v).to_vec(),
            TensorData::I32(v) => bytemuck::cast_slice(v).to_vec(),
        }
    }

    /// Builds a tensor from the device's bytes (at least `numel * size` of them).
    pub fn from_bytes(shape: &[usize], dtype: DType, bytes: &[u8]) -> Self {
        let n = numel(shape);
        let bytes = &bytes[..n * dtype.size()];
        let data = match dtype {
            DType::F32 => TensorData::F32(bytemuck::pod_collect_to_vec(bytes)),
            DType::F16 => TensorData::F16(bytemuck::pod_collect_to_vec(bytes)),
            DType::U32 => TensorData::U32(bytemuck::pod_collect_to_vec(bytes)),
            DType::I32 => TensorData::I32(bytemuck::pod_collect_to_vec(bytes)),
        };
        Self {
            shape: shape.to_vec(),
            data,
        }
    }

    /// Largest absolute difference to another f32 tensor of the same shape.
    pub fn max_abs_diff(&self, other: &HostTensor) -> f32 {
        assert_eq!(self.shape, other.shape, "shapes differ");
        self.as_f32()
            .iter()
            .zip(other.as_f32())
            .map(|(a, b)| {
                if a.is_nan() || b.is_nan() {
                    f32::INFINITY
                } else {
                    (a - b).abs()
                }
            })
            .fold(0.0, f32::max)
    }

    /// Largest absolute value of an f32 tensor.
    pub fn max_abs(&self) -> f32 {
        self.as_f32().iter().fold(0.0f32, |m, v| m.max(v.abs()))
    }
}

fn dtype_of(d: &TensorData) -> DType {
    match d {
        TensorData::F32(_) => DType::F32,
        TensorData::F16(_) => DType::F16,
        TensorData::U32(_) => DType::U32,
        TensorData::I32(_) => DType::I32,
    }
}
