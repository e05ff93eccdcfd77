//! Operators: one module per family, each with its shape rule, its plain Rust CPU
//! reference (the test oracle and the `cpu` backend) and its WGSL launches.

pub mod cast;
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
pub mod stereo;
pub mod topk;
pub mod tpv;
pub mod upsample;

use thiserror::Error;

use crate::tensor::{DType, HostTensor};
pub use launch::{Bind, DeviceCaps, Launch, TensorDesc};

/// An operator's shape, dtype or size error.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{0}")]
pub struct OpError(pub String);

pub fn op_err<T>(msg: impl Into<String>) -> Result<T, OpError> {
    Err(OpError(msg.into()))
}

/// Every operator the graph can hold.
#[derive(Clone, Debug)]
pub enum Op {
    /// y = f(x), elementwise.
    Unary(elementwise::UnaryOp),
    /// y = a (op) b, same shapes.
    Binary(elementwise::BinaryOp),
    /// y[c, ...] = x[c, ...] * scale[c] + shift[c] (folded BatchNorm), optional ReLU.
    ChannelAffine(elementwise::ChannelAffine),
    /// C[M, N] = A[M, K] B[K, N].
    MatMul,
    /// y[M, O] = x[M, I] W^T + b, W in PyTorch layout [O, I].
    Linear(matmul::Linear),
    /// 2D or 3D convolution with bias, optional residual input and ReLU.
    Conv(conv::Conv),
    /// 2D max pooling of [C, H, W] (padding counts as -inf).
    MaxPool2d(pool::MaxPool2d),
    /// Max over one axis of a tensor (e.g. a TPV plane pool of [C, X, Y, Z]).
    MaxAxis { axis: usize },
    /// Trilinear upsampling of [C, X, Y, Z] by an integer factor, align_corners=False.
    Upsample3d { factor: usize },
    /// LayerNorm over the channels (axis 0) of [C, ...].
    LayerNorm(reduce::LayerNorm),
    /// Softmax over the channels (axis 0) of [C, ...].
    Softmax,
    /// Index of the largest channel (axis 0) of [C, ...], ties to the lower index; u32.
    Argmax,
    /// out[k, r] = x[r, idx[k]] for x viewed as [R, S]: gathers columns and transposes
    /// (SPEC §4.4 anchor gather `F_fused[:, P_anc]^T`). Out-of-range indices give 0.
    GatherColumns,
    /// Converts between f32 and f16.
    Cast { to: DType },
    /// Crop + ImageNet normalisation of packed RGB pixels (SPEC §4.1).
    ImageNormalize(image::ImageNormalize),
    /// FLoSP lifting of image features into the feature grid (SPEC §4.2).
    Lift(lift::Lift),
    /// TPV aggregation, fusion and similarity (SPEC §4.4).
    TpvFuse(tpv::TpvFuse),
    /// Deterministic top-K indices of a score volume (SPEC §4.4 anchors).
    TopK(topk::TopK),
    /// Gaussian mean / scale / rotation / opacity from MLP_GS rows (SPEC §4.4).
    GaussianParams(gaussian::GaussianParams),
    /// Voxel head + Gaussian splatting + argmax in one pass (SPEC §4.5).
    HeadSplat(head::HeadSplat),
    /// A stage of semi-global stereo matching (census, cost, aggregation, ...).
    Stereo(stereo::StereoOp),
}

impl Op {
    /// Short name of the family, for profiles.
    pub fn kind(&self) -> &'static str {
        match self {
            Op::Unary(u) => u.name(),
            Op::Binary(b) => b.name(),
            Op::ChannelAffine(_) => "affine",
            Op::MatMul => "matmul",
            Op::Linear(_) => "linear",
            Op::Conv(c) => {
                if c.dims() == 3 {
                    "conv3d"
                } else {
                    "conv2d"
                }
            }
            Op::MaxPool2d(_) => "maxpool2d",
            Op::MaxAxis { .. } => "max_axis",
            Op::Upsample3d { .. } => "upsample3d",
            Op::LayerNorm(_) => "layernorm",
            Op::Softmax => "softmax",
            Op::Argmax => "argmax",
            Op::GatherColumns => "gather",
            Op::Cast { .. } => "cast",
            Op::ImageNormalize(_) => "image_norm",
            Op::Lift(_) => "lift",
            Op::TpvFuse(_) => "tpv_fuse",
            Op::TopK(_) => "topk",
            Op::GaussianParams(_) => "gaussians",
            Op::HeadSplat(_) => "head_splat",
            Op::Stereo(s) => s.name(),
        }
    }

    /// Whether input `i` may be an f16 tensor (f16 storage; the op computes in f32).
    pub fn reads_f16(&self, i: usize) -> bool {
        match self {
            Op::Conv(_) | Op::Cast { .. } => i < 2,
            Op::MaxPool2d(_)
            | Op::MaxAxis { .. }
            | Op::Upsample3d { .. }
            | Op::Softmax
            | Op::Lift(_)
            | Op::GatherColumns
            | Op::HeadSplat(_) => i == 0,
            Op::TpvFuse(_) => true,
            _ => false,
        }
    }

    /// Output shapes and dtypes from input shapes and dtypes.
    pub fn infer(&self, ins: &[(&[usize], DType)]) -> Result<Vec<(Vec<usize>, DType)>, OpError> {
        let want = match self {
            Op::Binary(_)
            | Op::MatMul
            | Op::GatherColumns
            | Op::Lift(_)
            | Op::GaussianParams(_) => 2,
            Op::Conv(c) if c.residual => 2,
            Op::HeadSplat(_) => 3,
            Op::TpvFuse(_) => 5,
            Op::Stereo(s) => s.inputs(),
            _ => 1,
        };
        if ins.len() != want {
            return op_err(format!(
                "{} takes {want} inputs, got {}",
                self.kind(),
                ins.len()
            ));
        }
        // A float input: f32, or also f16 where the op reads f16 (`reads_f16`).
        let f32_in = |i: usize| -> Result<(), OpError> {
            let half = self.reads_f16(i);
            if !(ins[i].1 == DType::F32 || half && ins[i].1 == DType::F16) {
                return op_err(format!(
                    "{} input {i} must be {}, got {:?}",
                    self.kind(),
                    if half { "f32 or f16" } else { "f32" },
                    ins[i].1
                ));
            }
            Ok(())
        };
        let shape0 = ins[0].0;
        let out = |s: Vec<usize>| Ok(vec![(s, DType::F32)]);
        // f16 storage: the output keeps the input's dtype.
        let same = |s: Vec<usize>| Ok(vec![(s, ins[0].1)]);
        match self {
            Op::Unary(_) => {
                f32_in(0)?;
                out(shape0.to_vec())
            }
            Op::Binary(_) => {
                f32_in(0)?;
                f32_in(1)?;
                if ins[0].0 != ins[1].0 {
                    return op_err(format!(
                        "{} needs equal shapes, got {:?} and {:?}",
                        self.kind(),
                        ins[0].0,
                        ins[1].0
                    ));
                }
                out(shape0.to_vec())
            }
            Op::ChannelAffine(a) => {
                f32_in(0)?;
                a.check(shape0)?;
                out(shape0.to_vec())
            }
            Op::MatMul => {
                f32_in(0)?;
                f32_in(1)?;
                matmul::matmul_shape(ins[0].0, ins[1].0).and_then(out)
            }
            Op::Linear(l) => {
                f32_in(0)?;
                l.shape(shape0).and_then(out)
            }
            Op::Conv(c) => {
                f32_in(0)?;
                let s = c.out_shape(shape0)?;
                if c.residual {
                    f32_in(1)?;
                    if ins[1].0 != s.as_slice() {
                        return op_err(format!(
                            "conv residual has shape {:?}, output is {s:?}",
                            ins[1].0
                        ));
                    }
                }
                if !matches!(c.out, DType::F32 | DType::F16) {
                    return op_err(format!("conv output must be f32 or f16, not {:?}", c.out));
                }
                let scratch = c.scratch_shape(&s).map(|sc| (sc, DType::F32));
                Ok(std::iter::once((s, c.out)).chain(scratch).collect())
            }
            Op::MaxPool2d(p) => {
                f32_in(0)?;
                p.out_shape(shape0).and_then(same)
            }
            Op::MaxAxis { axis } => {
                f32_in(0)?;
                pool::max_axis_shape(shape0, *axis).and_then(same)
            }
            Op::Upsample3d { factor } => {
                f32_in(0)?;
                upsample::out_shape(shape0, *factor).and_then(same)
            }
            Op::LayerNorm(n) => {
                f32_in(0)?;
                n.check(shape0)?;
                out(shape0.to_vec())
            }
            Op::Softmax => {
                f32_in(0)?;
                reduce::channel_shape(shape0)?;
                same(shape0.to_vec())
            }
            Op::Argmax => {
                f32_in(0)?;
                let (_, rest) = reduce::channel_shape(shape0)?;
                Ok(vec![(rest, DType::U32)])
            }
            Op::GatherColumns => {
                f32_in(0)?;
                if ins[1].1 != DType::U32 || ins[1].0.len() != 1 {
                    return op_err("gather indices must be a 1-D u32 tensor");
                }
                let (r, _) = reduce::channel_shape(shape0)?;
                out(vec![ins[1].0[0], r])
            }
            Op::Cast { to } => cast::out_dtype(ins[0].1, *to).map(|d| vec![(shape0.to_vec(), d)]),
            Op::ImageNormalize(n) => {
                if ins[0].1 != DType::U32 {
                    return op_err("image_norm takes u32 packed RGB pixels");
                }
                n.out_shape(shape0).and_then(out)
            }
            Op::Lift(l) => {
                f32_in(0)?;
                f32_in(1)?;
                let s = l.shapes(ins[0].0, ins[1].0)?;
                Ok(vec![(s[0].clone(), ins[0].1), (s[1].clone(), DType::U32)])
            }
            Op::TpvFuse(t) => {
                for i in 0..5 {
                    f32_in(i)?;
                }
                let shapes: Vec<&[usize]> = ins.iter().map(|(s, _)| *s).collect();
                // F_tpv and F_fused are stored like F_voxel; M_sim is f32.
                let dtypes = [ins[4].1, ins[4].1, DType::F32];
                Ok(t.shapes(&shapes)?.into_iter().zip(dtypes).collect())
            }
            Op::TopK(t) => {
                f32_in(0)?;
                let s = t.shapes(shape0)?;
                Ok(s.into_iter().map(|s| (s, DType::U32)).collect())
            }
            Op::GaussianParams(g) => {
                f32_in(0)?;
                if ins[1].1 != DType::U32 {
                    return op_err("gaussian params take u32 anchor indices");
                }
                g.shape(shape0, ins[1].0).and_then(out)
            }
            Op::HeadSplat(h) => {
                f32_in(0)?;
                for i in 1..3 {
                    f32_in(i)?;
                }
                let shapes: Vec<&[usize]> = ins.iter().map(|(s, _)| *s).collect();
                h.shapes(&shapes)
            }
            Op::Stereo(s) => s.infer(ins),
        }
    }

    /// Runs the CPU reference.
    pub fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
        match self {
            Op::Lift(l) => return l.cpu(x, ins[1]),
            Op::TpvFuse(t) => return t.cpu(ins),
            Op::TopK(t) => return t.cpu(x),
            Op::HeadSplat(h) => return h.cpu(x, ins[1], ins[2]),
            Op::Stereo(s) => return s.cpu(ins),
            _ => {}
        }
        vec![match self {
            Op::Unary(u) => elementwise::unary_cpu(*u, x),
            Op::Binary(b) => elementwise::binary_cpu(*b, x, ins[1]),
            Op::ChannelAffine(a) => a.cpu(x),
            Op::MatMul => matmul::matmul_cpu(x, ins[1], None, false),
            Op::Linear(l) => l.cpu(x),
            Op::Conv(c) => return c.with_scratch(c.cpu(x, ins.get(1).copied())),
            Op::MaxPool2d(p) => p.cpu(x),
            Op::MaxAxis { axis } => pool::max_axis_cpu(x, *axis),
            Op::Upsample3d { factor } => upsample::trilinear_cpu(x, *factor),
            Op::LayerNorm(n) => n.cpu(x),
            Op::Softmax => reduce::softmax_cpu(x),
            Op::Argmax => reduce::argmax_cpu(x),
            Op::GatherColumns => gather::gather_columns_cpu(x, ins[1]),
            Op::Cast { to } => cast::cast_cpu(x, *to),
            Op::ImageNormalize(n) => n.cpu(x),
            Op::GaussianParams(g) => g.cpu(x, ins[1]),
            Op::Lift(_) | Op::TpvFuse(_) | Op::TopK(_) | Op::HeadSplat(_) | Op::Stereo(_) => {
                unreachable!()
            }
        }]
    }

    /// The cpu backend's implementation: the SIMD GEMM fast path for convolutions and
    /// matrix products, the head over all threads with its Gaussians filtered per plane
    /// (same sums as the reference), the reference elsewhere.
    pub fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        match self {
            Op::HeadSplat(h) => h.cpu_fast(ins[0], ins[1], ins[2]),
            Op::Conv(c) => c.with_scratch(fast::conv(c, ins[0], ins.get(1).copied())),
            Op::MatMul => vec![fast::matmul(ins[0], ins[1], None, false)],
            Op::Linear(l) => vec![fast::linear(ins[0], &l.weight, l.bias.as_deref(), l.relu)],
            _ => self.cpu(ins),
        }
    }

    /// The kernel launches of this op on the GPU.
    pub fn launches(
        &self,
        ins: &[TensorDesc],
        outs: &[TensorDesc],
        caps: DeviceCaps,
    ) -> Result<Vec<Launch>, OpError> {
        let partwise = matches!(self, Op::Unary(_) | Op::Binary(_) | Op::ChannelAffine(_));
        // Stereo stages check their own tensors: their volumes split into row bands.
        let rows_split_ok = matches!(
            self,
            Op::Conv(_) | Op::MatMul | Op::Linear(_) | Op::Stereo(_)
        );
        if !partwise && !rows_split_ok {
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
        match self {
            Op::Unary(u) => Ok(elementwise::unary_launches(*u, &ins[0])),
            Op::Binary(b) => Ok(elementwise::binary_launches(*b, &ins[0])),
            Op::ChannelAffine(a) => Ok(a.launches(&ins[0])),
            Op::MatMul => matmul::matmul_launches(&ins[0], &ins[1], &outs[0]),
            Op::Linear(l) => Ok(l.launches(&ins[0], &outs[0])),
            Op::Conv(c) => c.launches(&ins[0], outs, caps),
            Op::MaxPool2d(p) => Ok(vec![p.launch(&ins[0].shape, &outs[0].shape)]),
            Op::MaxAxis { axis } => Ok(vec![pool::max_axis_launch(&ins[0].shape, *axis)]),
            Op::Upsample3d { factor } => Ok(vec![upsample::launch(&ins[0].shape, *factor)]),
            Op::LayerNorm(n) => Ok(vec![n.launch(&ins[0].shape)]),
            Op::Softmax => Ok(vec![reduce::channel_launch("softmax", &ins[0].shape)]),
            Op::Argmax => Ok(vec![reduce::channel_launch("argmax", &ins[0].shape)]),
            Op::GatherColumns => Ok(vec![gather::launch(&ins[0].shape, ins[1].shape[0])]),
            Op::Cast { .. } => Ok(vec![cast::launch(ins[0].numel())]),
            Op::ImageNormalize(n) => Ok(vec![n.launch(&ins[0].shape)]),
            Op::Lift(l) => Ok(vec![l.launch(&ins[0].shape)]),
            Op::TpvFuse(t) => Ok(vec![t.launch(&ins[4].shape)]),
            Op::TopK(t) => Ok(t.launches(ins[0].numel())),
            Op::GaussianParams(g) => Ok(vec![g.launch(ins[0].shape[0])]),
            Op::HeadSplat(h) => Ok(h.launches(&ins[0].shape, ins[1].shape[0])),
            Op::Stereo(s) => s.launches(ins, outs),
        }
    }

    /// Floating-point operations of one run, for GFLOP/s figures (multiply-add = 2).
    pub fn flops(&self, ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        let n_out: u64 = outs[0].iter().product::<usize>() as u64;
        match self {
            Op::MatMul => 2 * n_out * ins[0][1] as u64,
            Op::Linear(l) => 2 * n_out * l.in_features() as u64,
            Op::Conv(c) => 2 * n_out * c.macs_per_output(),
            // Per output voxel: 8 taps per channel, LayerNorm, the N x C projection.
            Op::HeadSplat(h) => 2 * n_out * (ins[0][0] * (8 + h.classes) + 3 * ins[0][0]) as u64,
            Op::Stereo(s) => s.work(outs),
            _ => n_out,
        }
    }
}
