//! 2D and 3D convolution with a fused epilogue: bias (folded BatchNorm), optional
//! residual add, optional ReLU — `y = relu(conv(x) + b + r)`.
//!
//! Both dimensionalities run over three spatial axes; a 2D convolution is a 3D one with
//! depth 1. Two kernels, chosen by what the device offers (`DeviceCaps`):
//! - shaders/conv_tiled.wgsl with subgroups: blocks of 16 output channels per workgroup,
//!   weights in a 64 KiB uniform array re-laid out at build time per launch as
//!   `[blocks, IC chunk, kd, kh, kw, 16]`, shared through subgroupBroadcast. Entry
//!   points for width-3 stride-1 kernels (`main_k3s1`), 1x1 kernels (`main_k1`, stride-1
//!   ones flattened to one axis) and any other (`main`).
//! - shaders/conv.wgsl otherwise: weights `[IC, kd, kh, kw, OC4]` (output channels
//!   fastest, padded to a multiple of 4) as vec4 storage loads, 4 output channels x 4
//!   consecutive outputs per thread; 1x1 stride-1 convs as one GEMM (pointwise.wgsl).
//!
//! Large tensors: input parts (ranges of input channels) are summed into the output
//! by successive launches; output parts (ranges of output channels) launch separately.
//!
//! f16 storage: input and residual may be f16 or f32 and the output is `out`. The sums
//! are f32 throughout: with an f16 output, conv_tiled.wgsl keeps the partial sums of
//! input-channel chunks in an f32 scratch (the op's second output, one block of 16
//! channels) and rounds once, when the last chunk applies the epilogue.

use std::sync::Arc;

use super::launch::{Bind, DeviceCaps, Launch, TensorDesc, UNIFORM_ARRAY_FLOATS};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// Output channels per launch of conv_tiled.wgsl (its 16 accumulator rows).
const TILE_OC: usize = 16;
/// Floats in conv_tiled.wgsl's uniform weight array.
const TILE_WEIGHTS: usize = UNIFORM_ARRAY_FLOATS;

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
}

/// Geometry normalised to three spatial axes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geom {
    pub ic: usize,
    pub oc: usize,
    pub i: [usize; 3],
    pub o: [usize; 3],
    pub k: [usize; 3],
    pub s: [usize; 3],
    pub p: [usize; 3],
}

impl Geom {
    /// The geometry words both kernels' `Params` start with: IC, the input's 3 axes,
    /// OC, the output's 3 axes, kernel, stride and padding per axis.
    fn words(&self, ic: usize, oc: usize) -> Vec<u32> {
        let mut w = vec![ic as u32];
        w.extend(self.i.map(|v| v as u32));
        w.push(oc as u32);
        for a in [self.o, self.k, self.s, self.p] {
            w.extend(a.map(|v| v as u32));
        }
        w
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

    /// Spatial dimensionality (2 or 3).
    pub fn dims(&self) -> usize {
        self.weight.shape.len().saturating_sub(2)
    }

    pub fn macs_per_output(&self) -> u64 {
        self.weight.shape[1..].iter().product::<usize>() as u64
    }

    pub(crate) fn geom(&self, x: &[usize]) -> Result<Geom, OpError> {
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

    /// The f32 scratch of an f16 output: partial sums of one block of 16 channels when
    /// its weights overflow the tiled kernel's uniform array (input-channel chunks), else
    /// one word.
    pub fn scratch_shape(&self, out_shape: &[usize]) -> Option<Vec<usize>> {
        (self.out == DType::F16).then(|| {
            if self.overflows_window(self.weight.shape[1]) {
                vec![TILE_OC, out_shape[1..].iter().product()]
            } else {
                vec![1]
            }
        })
    }

    /// Whether one block's weights for `ics` input channels overflow conv_tiled.wgsl's
    /// uniform array, so that the block runs in input-channel chunks.
    fn overflows_window(&self, ics: usize) -> bool {
        ics * self.weight.shape[2..].iter().product::<usize>() * TILE_OC > TILE_WEIGHTS
    }

    /// The outputs of a CPU run: `y`, and the (zero) scratch of an f16 output.
    pub fn with_scratch(&self, y: HostTensor) -> Vec<HostTensor> {
        let scratch = self
            .scratch_shape(&y.shape)
            .map(|s| HostTensor::zeros(&s, DType::F32));
        std::iter::once(y).chain(scratch).collect()
    }

    /// CPU reference: direct convolution, zero padding (f32 inputs; the cpu executor
    /// widens f16 tensors and rounds f16 outputs).
    pub fn cpu(&self, x: &HostTensor, residual: Option<&HostTensor>) -> HostTensor {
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

    /// A 1x1 convolution as one GEMM launch (shaders/pointwise.wgsl).
    fn pointwise_launch(&self, g: &Geom, npos: usize) -> Launch {
        let params = [
            g.oc as u32,
            g.ic as u32,
            npos as u32,
            self.relu as u32,
            self.residual as u32,
        ];
        Launch::new("pointwise.wgsl", "main", &params)
            .bind(Bind::Input { input: 0, part: 0 })
            .bind(Bind::Const(Arc::new(self.weight.to_bytes())))
            .bind(self.bias_bind(0..g.oc))
            .bind(self.residual_bind(0))
            .bind(Bind::Output { output: 0, part: 0 })
            .threads(g.oc.div_ceil(4) as u64 * (npos / 4) as u64)
    }

    /// Weights of input channels `ics` and output channels `ocs` as `[IC, kd, kh, kw, OC4]`
    /// (conv.wgsl), output channels padded with zeros to a multiple of 4.
    fn pack_weights(
        &self,
        g: &Geom,
        ics: std::ops::Range<usize>,
        ocs: std::ops::Range<usize>,
    ) -> Vec<f32> {
        let taps = g.k[0] * g.k[1] * g.k[2];
        let oc4 = ocs.len().div_ceil(4) * 4;
        let w = self.weight.as_f32();
        let mut packed = vec![0.0f32; ics.len() * taps * oc4];
        for (li, ic) in ics.clone().enumerate() {
            for t in 0..taps {
                for (lo, oc) in ocs.clone().enumerate() {
                    packed[(li * taps + t) * oc4 + lo] = w[(oc * g.ic + ic) * taps + t];
                }
            }
        }
        packed
    }

    /// The bias of output channels `ocs` (zeros without one), padded to a multiple of 4
    /// (conv.wgsl reads vec4s).
    fn bias_bind(&self, ocs: std::ops::Range<usize>) -> Bind {
        let mut bias = vec![0.0f32; ocs.len().div_ceil(4) * 4];
        if let Some(b) = &self.bias {
            bias[..ocs.len()].copy_from_slice(&b[ocs]);
        }
        Bind::Const(Arc::new(bytemuck::cast_slice(&bias).to_vec()))
    }

    /// Bindings 1-5 of both direct kernels: input part `pi`, the packed weights, the
    /// bias, the residual and the output part `po`.
    fn bind_io(&self, l: Launch, pi: usize, po: usize, packed: &[f32], bias: &Bind) -> Launch {
        l.bind(Bind::Input { input: 0, part: pi })
            .bind(Bind::Const(Arc::new(bytemuck::cast_slice(packed).to_vec())))
            .bind(bias.clone())
            .bind(self.residual_bind(po))
            .bind(Bind::Output {
                output: 0,
                part: po,
            })
    }

    /// The residual input's part `po`, or a dummy binding without a residual.
    fn residual_bind(&self, po: usize) -> Bind {
        if self.residual {
            Bind::Input { input: 1, part: po }
        } else {
            Bind::Const(Arc::new(vec![0u8; 16]))
        }
    }

    /// conv_tiled.wgsl: one launch per (output part, block of TILE_OC output channels,
    /// chunk of input channels whose weights fit the kernel's uniform array).
    fn tiled_launches(
        &self,
        g: &Geom,
        x: &TensorDesc,
        y: &TensorDesc,
        scratch_desc: Option<&TensorDesc>,
    ) -> Result<Vec<Launch>, OpError> {
        let taps = g.k[0] * g.k[1] * g.k[2];
        let k1 = g.k == [1, 1, 1] && g.p == [0, 0, 0];
        let pointwise = k1 && g.s == [1, 1, 1];
        // A 1x1 stride-1 conv sees the spatial axes as one.
        let flat;
        let g = if pointwise {
            let n = g.o.iter().product();
            flat = Geom {
                i: [1, 1, n],
                o: [1, 1, n],
                ..*g
            };
            &flat
        } else {
            g
        };
        let w = self.weight.as_f32();
        let positions = g.o[0] * g.o[1] * g.o[2].div_ceil(4);
        let per_block = positions.next_multiple_of(super::launch::WORKGROUP_SIZE as usize);
        let k3s1 = g.k[2] == 3 && g.s[2] == 1;
        let (entry, aligned) = if k1 {
            ("main_k1", pointwise && g.i[2] % 4 == 0)
        } else if k3s1 {
            ("main_k3s1", g.p[2] == 1 && g.i[2] % 4 == 0)
        } else {
            ("main", false)
        };
        // An f16 output keeps one block's partial sums in the f32 scratch (output 1).
        let partial = self.out == DType::F16;
        let scratch = if partial {
            Bind::Output { output: 1, part: 0 }
        } else {
            Bind::Const(Arc::new(vec![0u8; 16]))
        };
        let n_parts = x.parts.len();
        // Input channels per launch: all of a part's when a block's weights fit the
        // uniform array, else chunks.
        let chunk_of = |ics: &std::ops::Range<usize>| {
            if self.overflows_window(ics.len()) {
                TILE_WEIGHTS / (TILE_OC * taps)
            } else {
                ics.len()
            }
        };
        let positions: usize = y.shape[1..].iter().product();
        let chunked = n_parts > 1 || self.overflows_window(g.ic);
        if let Some(d) = scratch_desc.filter(|_| chunked) {
            if !d.is_single() || d.numel() < TILE_OC * positions {
                return op_err(format!(
                    "conv to f16 {:?}: its partial sums need an f32 scratch of 16 channels \
                     in one storage binding",
                    y.shape
                ));
            }
        }
        let mut out = Vec::new();
        for (po, ocs) in y.parts.iter().enumerate() {
            let bias = self.bias_bind(ocs.clone());
            let n_blocks = ocs.len().div_ceil(TILE_OC);
            // The launches as (input part, first block, blocks, first IC of the part, ICs).
            let mut seq = Vec::new();
            if partial && n_parts > 1 {
                // Block by block, so that one block's partial sums are finished before
                // the next block's start.
                for b0 in 0..n_blocks {
                    for (pi, ics) in x.parts.iter().enumerate() {
                        let chunk = chunk_of(ics);
                        for ic0 in (0..ics.len()).step_by(chunk) {
                            seq.push((pi, b0, 1, ic0, chunk.min(ics.len() - ic0)));
                        }
                    }
                }
            } else {
                for (pi, ics) in x.parts.iter().enumerate() {
                    // Several whole channel blocks per launch when a block's weights for
                    // all of the part's input channels fit the uniform array (small late
                    // layers: few positions, many channels); else one block and chunks.
                    let chunk = chunk_of(ics);
                    let per_launch = if chunk == ics.len() {
                        (TILE_WEIGHTS / (ics.len() * taps * TILE_OC)).min(n_blocks)
                    } else {
                        1
                    };
                    for b0 in (0..n_blocks).step_by(per_launch) {
                        for ic0 in (0..ics.len()).step_by(chunk) {
                            let blocks = per_launch.min(n_blocks - b0);
                            seq.push((pi, b0, blocks, ic0, chunk.min(ics.len() - ic0)));
                        }
                    }
                }
            }
            for (pi, b0, blocks, ic0, n_ic) in seq {
                let ics = &x.parts[pi];
                let first = pi == 0 && ic0 == 0;
                let last = pi + 1 == n_parts && ic0 + n_ic == ics.len();
                // [block, chunk IC, kd, kh, kw, TILE_OC], zero-padded to the array size
                // (channels past the part's end are zero).
                let mut packed = vec![0.0f32; TILE_WEIGHTS];
                for bl in 0..blocks {
                    for li in 0..n_ic {
                        let ic = ics.start + ic0 + li;
                        for t in 0..taps {
                            let dst = ((bl * n_ic + li) * taps + t) * TILE_OC;
                            for lo in 0..TILE_OC {
                                let oc = (b0 + bl) * TILE_OC + lo;
                                if oc < ocs.len() {
                                    packed[dst + lo] = w[((ocs.start + oc) * g.ic + ic) * taps + t];
                                }
                            }
                        }
                    }
                }
                let mut params = g.words(n_ic, ocs.len());
                params.extend([
                    (b0 * TILE_OC) as u32,
                    ic0 as u32,
                    blocks as u32,
                    per_block as u32,
                    !first as u32,
                    last as u32,
                    (last && self.relu) as u32,
                    (last && self.residual) as u32,
                    partial as u32,
                ]);
                let launch = Launch::new("conv_tiled.wgsl", entry, &params);
                out.push(
                    self.bind_io(launch, pi, po, &packed, &bias)
                        .bind(Bind::Input { input: 0, part: pi })
                        .bind(scratch.clone())
                        .constant("ALIGNED", aligned as u8 as f64)
                        .threads((blocks * per_block) as u64),
                );
            }
        }
        Ok(out)
    }

    /// Launches on `x` giving `outs` (`y`, and the scratch of an f16 output).
    pub fn launches(
        &self,
        x: &TensorDesc,
        outs: &[TensorDesc],
        caps: DeviceCaps,
    ) -> Result<Vec<Launch>, OpError> {
        let y = &outs[0];
        let g = self.geom(&x.shape)?;
        let npos = g.o[0] * g.o[1] * g.o[2];
        let pointwise = g.k == [1, 1, 1] && g.s == [1, 1, 1] && g.p == [0, 0, 0];
        if caps.subgroups && TILE_OC * g.k.iter().product::<usize>() <= TILE_WEIGHTS {
            return self.tiled_launches(&g, x, y, outs.get(1));
        }
        if pointwise && x.is_single() && y.is_single() && g.ic % 4 == 0 && npos % 4 == 0 {
            return Ok(vec![self.pointwise_launch(&g, npos)]);
        }
        if self.out == DType::F16 && !x.is_single() {
            return op_err(format!(
                "conv input {:?} exceeds one storage binding: an f16 output then needs an \
                 adapter with subgroups (or --precision f32)",
                x.shape
            ));
        }
        let mut out = Vec::new();
        for (po, ocs) in y.parts.iter().enumerate() {
            let oc4 = ocs.len().div_ceil(4) * 4;
            let bias = self.bias_bind(ocs.clone());
            let n_in = x.parts.len();
            for (pi, ics) in x.parts.iter().enumerate() {
                let last = pi + 1 == n_in;
                let mut params = g.words(ics.len(), ocs.len());
                params.extend([
                    oc4 as u32,
                    (pi > 0) as u32,                // accumulate onto the output
                    last as u32,                    // apply the epilogue
                    (last && self.relu) as u32,     // relu
                    (last && self.residual) as u32, // residual
                ]);
                let packed = self.pack_weights(&g, ics.clone(), ocs.clone());
                let threads = (oc4 / 4) as u64 * (g.o[0] * g.o[1] * g.o[2].div_ceil(4)) as u64;
                let launch = Launch::new("conv.wgsl", "main", &params);
                out.push(
                    self.bind_io(launch, pi, po, &packed, &bias)
                        .threads(threads),
                );
            }
        }
        Ok(out)
    }
}
