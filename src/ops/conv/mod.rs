//! 2D and 3D convolution with a fused epilogue: bias (folded BatchNorm), optional
//! residual add, optional ReLU — `y = relu(conv(x) + b + r)`.
//!
//! Both dimensionalities run over three spatial axes; a 2D convolution is a 3D one with
//! depth 1. Two kernels, chosen by what the device offers (`DeviceCaps`):
//! - shaders/conv_tiled.wgsl with subgroups: blocks of 16 output channels per workgroup,
//!   weights in a 64 KiB uniform array re-laid out at build time per launch as
//!   `[blocks, IC chunk, kd, kh, kw, 16]`, shared through subgroupBroadcast. Entry
//!   points for width-3 stride-1 kernels (`main_k3s1`), width-3 stride-2 (`main_k3s2`),
//!   width-7 stride-2 (`main_k7s2`, the ResNet stem), 1x1 kernels (`main_k1`, stride-1
//!   ones flattened to one axis) and any other (`main`). The width-3 and width-7
//!   entries run a row's taps in one loop iteration from the row's distinct inputs,
//!   `main_k1` four input channels an iteration, and output rows of a multiple of 4
//!   store vec4s (`OUT4`). On llvmpipe every storage access is a loop over the SIMD
//!   lanes and every loop iteration writes the 64 accumulators back under the
//!   execution mask, which is what these shapes save.
//! - shaders/conv.wgsl otherwise: weights `[IC, kd, kh, kw, OC4]` (output channels
//!   fastest, padded to a multiple of 4) as vec4 storage loads, 4 output channels x 4
//!   consecutive outputs per thread; 1x1 stride-1 convs as one GEMM (pointwise.wgsl).
//!
//! `schedule` chooses the kernel and cuts the work into launches (pure, tested);
//! `launches` packs the weights and builds the launches with their typed parameters.
//!
//! Large tensors: input parts (ranges of input channels) are summed into the output
//! by successive launches; output parts (ranges of output channels) launch separately.
//!
//! f16 storage: input and residual may be f16 or f32 and the output is `out`. The sums
//! are f32 throughout: with an f16 output, conv_tiled.wgsl keeps the partial sums of
//! input-channel chunks in an f32 scratch (the op's second output, one block of 16
//! channels) and rounds once, when the last chunk applies the epilogue.

use std::sync::Arc;

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::fast;
use super::launch::{DeviceCaps, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};
use schedule::{Kernel, TILE_OC};

mod launches;
pub mod schedule;
pub mod winograd_gpu;

#[derive(Clone, Debug)]
pub struct Conv {
    /// `[OC, IC, kh, kw]` (2D) or `[OC, IC, kd, kh, kw]` (3D), PyTorch layout.
    pub weight: Arc<HostTensor>,
    pub bias: Option<Vec<f32>>,
    /// Per spatial axis.
    pub stride: Vec<usize>,
    pub padding: Vec<usize>,
    pub relu: bool,
    /// Whether the op takes a second input added before the ReLU.
    pub residual: bool,
    /// The output's dtype: f32, or f16 (storage; the sums stay f32).
    pub out: DType,
    /// Whether the convolutions Winograd applies to run it (both backends; on unless
    /// `SPHERE_NO_WINOGRAD` is set when the op is made).
    pub winograd: bool,
    /// The GPU Winograd path's bound on one block's transformed values; `None`: the
    /// default ([`winograd_gpu::BLOCK_BYTES`], or [`winograd_gpu::BLOCK_BYTES_F16`] for
    /// an f16 output). `SPHERE_WINOGRAD_BLOCK_MIB` sets it when the op is made.
    pub winograd_block_bytes: Option<usize>,
    /// The fewest input and output channels for which the GPU runs Winograd
    /// ([`winograd_gpu::MIN_CHANNELS`]; the cpu backend runs it at any count).
    pub winograd_min_channels: usize,
    /// Winograd-transformed weights, made on first use (by either backend).
    pub winograd_weights: super::winograd::WeightCache,
    /// The most scratch texels a conv on subgroups stages at once
    /// ([`crate::ops::launch::STAGE_TEXELS`]; tests make it small, to cut a 1x1 conv's
    /// positions into ranges and another window's input channels into chunks).
    pub stage_texels: usize,
    /// How a window conv on subgroups stages its input: `None` as the op decides (by
    /// kernel taps where its rows are not read as aligned vec4s and that adds no
    /// chunks), `Some(true)` by taps, `Some(false)` as it lies (for tests and A/B runs).
    pub stage_by_taps: Option<bool>,
}

/// Geometry normalised to three spatial axes.
#[derive(Clone, Copy, Debug)]
pub struct Geom {
    pub ic: usize,
    pub oc: usize,
    pub i: [usize; 3],
    pub o: [usize; 3],
    pub k: [usize; 3],
    pub s: [usize; 3],
    pub p: [usize; 3],
}

impl Geom {
    /// Taps of the kernel window.
    pub fn taps(&self) -> usize {
        self.k.iter().product()
    }
    /// Output positions.
    pub fn positions(&self) -> usize {
        self.o.iter().product()
    }
    /// A 1x1 kernel with stride 1 and no padding: a GEMM over the positions.
    pub fn is_pointwise(&self) -> bool {
        self.k == [1, 1, 1] && self.s == [1, 1, 1] && self.p == [0, 0, 0]
    }
}

impl Conv {
    /// A conv with the same stride and padding on every axis.
    pub fn new(weight: HostTensor, bias: Option<Vec<f32>>, stride: usize, padding: usize) -> Self {
        let dims = weight.shape.len().saturating_sub(2);
        Self {
            weight: Arc::new(weight),
            bias,
            stride: vec![stride; dims],
            padding: vec![padding; dims],
            relu: false,
            residual: false,
            out: DType::F32,
            winograd: super::winograd::enabled(),
            winograd_block_bytes: winograd_gpu::block_bytes_from_env(),
            winograd_min_channels: winograd_gpu::MIN_CHANNELS,
            winograd_weights: Default::default(),
            stage_texels: super::launch::STAGE_TEXELS,
            stage_by_taps: None,
        }
    }
    /// Stores the output as `dtype` (f32 or f16).
    pub fn storing(mut self, dtype: DType) -> Self {
        self.out = dtype;
        self
    }
    pub fn relu(mut self, on: bool) -> Self {
        self.relu = on;
        self
    }
    pub fn with_residual(mut self, on: bool) -> Self {
        self.residual = on;
        self
    }
    /// Runs Winograd where it applies (`on`), or the direct kernels.
    pub fn winograd(mut self, on: bool) -> Self {
        self.winograd = on;
        self
    }
    /// Runs the GPU Winograd path from `n` input and output channels on.
    pub fn winograd_min_channels(mut self, n: usize) -> Self {
        self.winograd_min_channels = n;
        self
    }
    /// Bounds the GPU Winograd path's blocks of transformed values to `bytes`.
    pub fn winograd_block_bytes(mut self, bytes: usize) -> Self {
        self.winograd_block_bytes = Some(bytes);
        self
    }

    /// Stages at most `texels` scratch texels at once (on subgroups).
    pub fn stage_texels(mut self, texels: usize) -> Self {
        self.stage_texels = texels.max(1);
        self
    }

    /// Stages a window conv's input by kernel taps (`Some(true)`), as it lies
    /// (`Some(false)`) or as the op decides (`None`); see [`Conv::stage_by_taps`].
    pub fn staging_by_taps(mut self, taps: Option<bool>) -> Self {
        self.stage_by_taps = taps;
        self
    }

    /// Spatial dimensionality (2 or 3).
    pub fn dims(&self) -> usize {
        self.weight.shape.len().saturating_sub(2)
    }

    pub fn macs_per_output(&self) -> u64 {
        self.weight.shape[1..].iter().product::<usize>() as u64
    }

    pub fn geom(&self, x: &[usize]) -> Result<Geom, OpError> {
        let d = self.dims();
        let w = &self.weight.shape;
        if !(d == 2 || d == 3) || self.stride.len() != d || self.padding.len() != d {
            return op_err(format!(
                "conv weight {w:?} with stride {:?} and padding {:?} is not a 2D or 3D conv",
                self.stride, self.padding
            ));
        }
        if x.len() != d + 1 || x[0] != w[1] {
            return op_err(format!(
                "conv{d}d with weight {w:?} takes [{}, ...{d} axes], got {x:?}",
                w[1]
            ));
        }
        if let Some(b) = &self.bias {
            if b.len() != w[0] {
                return op_err(format!(
                    "conv bias has {} values for {} channels",
                    b.len(),
                    w[0]
                ));
            }
        }
        let lift = |v: &[usize], fill: usize| -> [usize; 3] {
            if d == 2 {
                [fill, v[0], v[1]]
            } else {
                [v[0], v[1], v[2]]
            }
        };
        let (i, k, s, p) = (
            lift(&x[1..], 1),
            lift(&w[2..], 1),
            lift(&self.stride, 1),
            lift(&self.padding, 0),
        );
        let mut o = [0; 3];
        for a in 0..3 {
            if s[a] == 0 || i[a] + 2 * p[a] < k[a] {
                return op_err(format!(
                    "conv{d}d: input {x:?} too small for kernel {w:?} with padding {:?}",
                    self.padding
                ));
            }
            o[a] = (i[a] + 2 * p[a] - k[a]) / s[a] + 1;
        }
        Ok(Geom {
            ic: w[1],
            oc: w[0],
            i,
            o,
            k,
            s,
            p,
        })
    }

    pub fn out_shape(&self, x: &[usize]) -> Result<Vec<usize>, OpError> {
        let g = self.geom(x)?;
        let mut s = vec![g.oc];
        s.extend_from_slice(if self.dims() == 2 { &g.o[1..] } else { &g.o });
        Ok(s)
    }

    /// The f32 scratch outputs on input shape `x`: none for the GPU Winograd path
    /// ([`winograd_gpu::Plan`]: its V and M are in the executor's scratch textures);
    /// else, for an f16 output, the partial sums of one block of 16 channels when its
    /// weights overflow the tiled kernel's uniform array (input-channel chunks), or one
    /// word.
    pub fn scratch_shapes(&self, x: &[usize]) -> Vec<Vec<usize>> {
        if self.gpu_winograd(x).is_some() {
            return Vec::new();
        }
        if self.out != DType::F16 {
            return Vec::new();
        }
        let taps = self.weight.shape[2..].iter().product();
        // (A staged input adds no chunks to an f16 conv: `window_staging`.)
        if schedule::overflows(self.weight.shape[1], taps) {
            let out = self.out_shape(x).expect("shape checked by the graph");
            vec![vec![TILE_OC, out[1..].iter().product()]]
        } else {
            vec![vec![1]]
        }
    }

    /// The outputs of a CPU run: `y`, and the (zero) scratch outputs.
    fn with_scratch(&self, x: &[usize], y: HostTensor) -> Vec<HostTensor> {
        let scratch = self
            .scratch_shapes(x)
            .into_iter()
            .map(|s| HostTensor::zeros(&s, DType::F32));
        std::iter::once(y).chain(scratch).collect()
    }

    /// CPU reference: direct convolution, zero padding (f32 inputs; the cpu executor
    /// widens f16 tensors and rounds f16 outputs).
    pub fn reference(&self, x: &HostTensor, residual: Option<&HostTensor>) -> HostTensor {
        let g = self.geom(&x.shape).expect("shape checked by the graph");
        let out_shape = self.out_shape(&x.shape).expect("checked");
        let (xv, wv) = (x.as_f32(), self.weight.as_f32());
        let [id, ih, iw] = g.i;
        let [od, oh, ow] = g.o;
        let [kd, kh, kw] = g.k;
        let mut y = vec![0.0f32; g.oc * od * oh * ow];
        for oc in 0..g.oc {
            let yc = &mut y[oc * od * oh * ow..(oc + 1) * od * oh * ow];
            for ic in 0..g.ic {
                for a in 0..kd {
                    for b in 0..kh {
                        for c in 0..kw {
                            let w = wv[(((oc * g.ic + ic) * kd + a) * kh + b) * kw + c];
                            for z in 0..od {
                                let iz = (z * g.s[0] + a) as isize - g.p[0] as isize;
                                if iz < 0 || iz >= id as isize {
                                    continue;
                                }
                                for yy in 0..oh {
                                    let iy = (yy * g.s[1] + b) as isize - g.p[1] as isize;
                                    if iy < 0 || iy >= ih as isize {
                                        continue;
                                    }
                                    let row = ((ic * id + iz as usize) * ih + iy as usize) * iw;
                                    let out_row = (z * oh + yy) * ow;
                                    for xx in 0..ow {
                                        let ix = (xx * g.s[2] + c) as isize - g.p[2] as isize;
                                        if ix >= 0 && ix < iw as isize {
                                            yc[out_row + xx] += w * xv[row + ix as usize];
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
            let b = self.bias.as_ref().map_or(0.0, |b| b[oc]);
            let r = residual.map(|r| &r.as_f32()[oc * od * oh * ow..(oc + 1) * od * oh * ow]);
            for (i, v) in yc.iter_mut().enumerate() {
                *v += b + r.map_or(0.0, |r| r[i]);
                if self.relu {
                    *v = v.max(0.0);
                }
            }
        }
        HostTensor::f32(&out_shape, y)
    }
}

impl OpKernel for Conv {
    fn name(&self) -> &'static str {
        if self.dims() == 3 {
            "conv3d"
        } else {
            "conv2d"
        }
    }
    fn arity(&self) -> usize {
        1 + self.residual as usize
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::F32OrF16
    }

    /// Outputs: `y` in the conv's dtype, then its f32 scratch ([`Conv::scratch_shapes`]).
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let s = self.out_shape(ins[0].0)?;
        if self.residual && ins[1].0 != s.as_slice() {
            return op_err(format!(
                "conv residual has shape {:?}, output is {s:?}",
                ins[1].0
            ));
        }
        if !matches!(self.out, DType::F32 | DType::F16) {
            return op_err(format!(
                "conv output must be f32 or f16, not {:?}",
                self.out
            ));
        }
        let scratch = self
            .scratch_shapes(ins[0].0)
            .into_iter()
            .map(|sc| (sc, DType::F32));
        Ok(std::iter::once((s, self.out)).chain(scratch).collect())
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let y = self.reference(ins[0], ins.get(1).copied());
        self.with_scratch(&ins[0].shape, y)
    }

    /// The SIMD GEMM fast path (im2col).
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let y = fast::conv(self, ins[0], ins.get(1).copied());
        self.with_scratch(&ins[0].shape, y)
    }

    /// Launches on `x` giving `outs` (`y`, then the scratch outputs).
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], caps: DeviceCaps) -> Launches {
        let (x, y) = (&ins[0], &outs[0]);
        let g = self.geom(&x.shape)?;
        if let Some(plan) = self.gpu_winograd(&x.shape) {
            return self.winograd_launches(&g, &plan, ins, outs, caps);
        }
        if y.over_input.is_some() {
            return op_err("only the Winograd path writes a conv's output over its residual");
        }
        match schedule::kernel(&g, caps, x.is_single() && y.is_single()) {
            Kernel::Tiled {
                entry,
                aligned,
                out4,
                flat,
            } => self.tiled_launches(&g, entry, [aligned, out4], flat, x, y, outs.get(1)),
            Kernel::Pointwise => Ok(vec![self.pointwise_launch(&g)]),
            Kernel::Direct => self.direct_launches(&g, x, y),
        }
    }

    /// The GPU Winograd path's output transform reads each residual element right
    /// before it writes the output there, from the same thread: it can write the
    /// output over the residual.
    fn in_place(&self, ins: &[InputMeta]) -> Option<(usize, usize)> {
        (self.residual && self.gpu_winograd(ins[0].0).is_some()).then_some((0, 1))
    }

    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        2 * outs[0].iter().product::<usize>() as u64 * self.macs_per_output()
    }

    fn splits(&self) -> bool {
        true
    }
}
