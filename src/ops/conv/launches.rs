//! The convolution kernels' parameters (one `#[repr(C)]` struct per WGSL `Params`,
//! the geometry prefix shared as in shaders/conv_geom.wgsl), their weight layouts and
//! their launches.

use std::ops::Range;
use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::schedule::{tiled_steps, TiledStep, TILE_OC, TILE_WEIGHTS};
use super::{Conv, Geom};
use crate::ops::launch::{
    stage_rows, staging, unused, Bind, Launch, ScratchTex, TensorDesc, WORKGROUP_SIZE,
};
use crate::ops::{op_err, Launches};
use crate::tensor::DType;

/// The geometry both direct kernels' `Params` start with (`ConvGeom` of
/// shaders/conv_geom.wgsl): input channels and axes, output channels and axes, then
/// kernel, stride and padding per axis, padded to 16 bytes (a uniform struct member).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ConvGeom {
    ic: u32,
    i: [u32; 3],
    oc: u32,
    o: [u32; 3],
    k: [u32; 3],
    s: [u32; 3],
    p: [u32; 3],
    _pad: [u32; 3],
}

/// `g` with `ic` input channels and `oc` output channels (one launch's share).
fn conv_geom(g: &Geom, ic: usize, oc: usize) -> ConvGeom {
    let u = |a: [usize; 3]| a.map(|v| v as u32);
    ConvGeom {
        ic: ic as u32,
        i: u(g.i),
        oc: oc as u32,
        o: u(g.o),
        k: u(g.k),
        s: u(g.s),
        p: u(g.p),
        _pad: [0; 3],
    }
}

/// The epilogue switches of one launch: input parts or chunks after the first add
/// onto the output, the last applies bias, residual and ReLU.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Epilogue {
    accumulate: u32,
    epilogue: u32,
    relu: u32,
    residual: u32,
}

/// The uniform of conv.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct DirectParams {
    g: ConvGeom,
    /// Output channels rounded up to 4 (the weights' and bias's layout).
    oc4: u32,
    epilogue: Epilogue,
}

/// The uniform of conv_tiled.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TiledParams {
    g: ConvGeom,
    /// First output channel of this launch's first block, first input channel of its
    /// chunk; blocks in this launch, threads per block.
    oc0: u32,
    ic0: u32,
    blocks: u32,
    per_block: u32,
    epilogue: Epilogue,
    /// Partial sums go through the f32 scratch (an f16 output).
    partial: u32,
    /// The launch's output positions (vec4 columns): `ns` from `s0`.
    s0: u32,
    ns: u32,
}

/// The uniform of conv_stage.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct StageParams {
    g: ConvGeom,
    ic0: u32,
    ics: u32,
    s0: u32,
    ns: u32,
}

/// The uniform of pointwise.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PointwiseParams {
    oc: u32,
    ic: u32,
    s: u32,
    relu: u32,
    residual: u32,
}

/// How a conv_tiled.wgsl launch reads its input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Staged {
    /// From the storage buffer.
    No,
    /// `main_k1`'s TEX: staged by output columns (conv_stage.wgsl `main`).
    Columns,
    /// The window entries' TEX_PLAIN: the input planes as they lie (stage_rows.wgsl).
    Plain,
    /// The window entries' TEX_TAPS: by (input row, kernel tap, column block)
    /// (conv_stage.wgsl `main_taps`).
    Taps,
}

fn const_bind(values: &[f32]) -> Bind {
    Bind::Const(Arc::new(bytemuck::cast_slice(values).to_vec()))
}

impl Conv {
    fn epilogue(&self, first: bool, last: bool) -> Epilogue {
        Epilogue {
            accumulate: !first as u32,
            epilogue: last as u32,
            relu: (last && self.relu) as u32,
            residual: (last && self.residual) as u32,
        }
    }

    /// A 1x1 convolution as one GEMM launch (shaders/pointwise.wgsl).
    pub(super) fn pointwise_launch(&self, g: &Geom) -> Launch {
        let npos = g.positions();
        let params = PointwiseParams {
            oc: g.oc as u32,
            ic: g.ic as u32,
            s: npos as u32,
            relu: self.relu as u32,
            residual: self.residual as u32,
        };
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
    fn pack_direct(&self, g: &Geom, ics: Range<usize>, ocs: Range<usize>) -> Vec<f32> {
        let taps = g.taps();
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

    /// Weights of `blocks` blocks of [`TILE_OC`] output channels from block `b0` of
    /// `ocs`, for input channels `ics`, as `[block, IC, kd, kh, kw, TILE_OC]`
    /// (conv_tiled.wgsl), zero-padded to the uniform array (channels past `ocs` are 0).
    fn pack_tiled(
        &self,
        g: &Geom,
        ics: Range<usize>,
        ocs: &Range<usize>,
        b0: usize,
        blocks: usize,
    ) -> Vec<f32> {
        let taps = g.taps();
        let w = self.weight.as_f32();
        let mut packed = vec![0.0f32; TILE_WEIGHTS];
        for bl in 0..blocks {
            for (li, ic) in ics.clone().enumerate() {
                for t in 0..taps {
                    let dst = ((bl * ics.len() + li) * taps + t) * TILE_OC;
                    for lo in 0..TILE_OC {
                        let oc = (b0 + bl) * TILE_OC + lo;
                        if oc < ocs.len() {
                            packed[dst + lo] = w[((ocs.start + oc) * g.ic + ic) * taps + t];
                        }
                    }
                }
            }
        }
        packed
    }

    /// The bias of output channels `ocs` (zeros without one), padded to a multiple of 4
    /// (conv.wgsl reads vec4s).
    pub(super) fn bias_bind(&self, ocs: Range<usize>) -> Bind {
        let mut bias = vec![0.0f32; ocs.len().div_ceil(4) * 4];
        if let Some(b) = &self.bias {
            bias[..ocs.len()].copy_from_slice(&b[ocs]);
        }
        const_bind(&bias)
    }

    /// Bindings 1-5 of conv.wgsl: input part `pi`, the packed weights, the
    /// bias, the residual and the output part `po`.
    fn bind_io(&self, l: Launch, pi: usize, po: usize, packed: &[f32], bias: &Bind) -> Launch {
        l.bind(Bind::Input { input: 0, part: pi })
            .bind(const_bind(packed))
            .bind(bias.clone())
            .bind(self.residual_bind(po))
            .bind(Bind::Output {
                output: 0,
                part: po,
            })
    }

    /// The residual input's part `po`, or an unused binding without a residual.
    fn residual_bind(&self, po: usize) -> Bind {
        Bind::input_or_unused(self.residual, 1, po)
    }

    /// conv.wgsl: one launch per (output part, input part); later input parts add onto
    /// the output.
    pub(super) fn direct_launches(&self, g: &Geom, x: &TensorDesc, y: &TensorDesc) -> Launches {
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
                let params = DirectParams {
                    g: conv_geom(g, ics.len(), ocs.len()),
                    oc4: oc4 as u32,
                    epilogue: self.epilogue(pi == 0, pi + 1 == n_in),
                };
                let packed = self.pack_direct(g, ics.clone(), ocs.clone());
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

    /// conv_tiled.wgsl `entry`: one launch per (output part, [`tiled_steps`]), with
    /// its overrides `[ALIGNED, OUT4]`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn tiled_launches(
        &self,
        g: &Geom,
        entry: &'static str,
        [aligned, out4]: [bool; 2],
        flat: bool,
        x: &TensorDesc,
        y: &TensorDesc,
        scratch_desc: Option<&TensorDesc>,
    ) -> Launches {
        // 1x1: the input staged in the scratch texture by columns (below); any other
        // window: its input channels by kernel taps or as they lie, in chunks the
        // texture holds.
        let tex = entry == "main_k1" && staging();
        // A strided 1x1 conv staged by columns whose output rows are no multiple of 4
        // but whose positions are runs on them flattened too (`flat_out`): the staging
        // maps each to its input (conv_stage.wgsl FLAT_OUT) and the products store
        // whole vec4s (OUT4), not one output at a time. `full`'s layer3.0 downsample
        // (512 -> 1024, 24 x 77 outputs): 140-164 -> 120-127 ms. With SHIFT4 instead
        // (layer2.0's, 47 x 153) it measured no faster and is not used.
        let flat_out = tex && !flat && !out4 && g.positions().is_multiple_of(4);
        let unflattened = g;
        // A 1x1 stride-1 conv sees the spatial axes as one.
        let flattened;
        let (g, out4) = if flat || flat_out {
            let n = g.positions();
            flattened = Geom {
                i: [1, 1, n],
                o: [1, 1, n],
                s: [1; 3],
                ..*g
            };
            (&flattened, n.is_multiple_of(4))
        } else {
            (g, out4)
        };
        let positions = g.o[0] * g.o[1] * g.o[2].div_ceil(4);
        let per_block = positions.next_multiple_of(WORKGROUP_SIZE as usize);
        // An f16 output keeps one block's partial sums in the f32 scratch (output 1).
        let partial = self.out == DType::F16;
        let scratch = Bind::output_or_unused(partial, 1, 0);
        let (window, max_chunk) = match self.window_staging(g, entry, aligned, partial) {
            Some((how, chunk)) => (how, Some(chunk)),
            None => (Staged::No, None),
        };
        let staged_as = if tex { Staged::Columns } else { window };
        // The launches' steps, per output part.
        let part_steps: Vec<Vec<TiledStep>> = y
            .parts
            .iter()
            .map(|o| {
                let n_blocks = o.len().div_ceil(TILE_OC);
                let max = max_chunk.unwrap_or(usize::MAX);
                tiled_steps(n_blocks, &x.parts, g.taps(), partial, max)
            })
            .collect();
        let chunked =
            x.parts.len() > 1 || part_steps.iter().flatten().any(|st| !(st.first && st.last));
        if let Some(d) = scratch_desc.filter(|_| chunked) {
            let outputs: usize = y.shape[1..].iter().product();
            if !d.is_single() || d.numel() < TILE_OC * outputs {
                return op_err(format!(
                    "conv to f16 {:?}: its partial sums need an f32 scratch of 16 channels \
                     in one storage binding",
                    y.shape
                ));
            }
        }
        // 1x1: in ranges of positions that fit `stage_texels` for the largest
        // input-channel chunk.
        let ranges: Vec<Range<usize>> = if tex {
            let max_ics = part_steps
                .iter()
                .flatten()
                .map(|st| st.ics)
                .max()
                .unwrap_or(1);
            let per = (self.stage_texels / max_ics).max(1);
            (0..positions)
                .step_by(per)
                .map(|s| s..(s + per).min(positions))
                .collect()
        } else {
            std::iter::once(0..positions).collect()
        };
        let mut out = Vec::new();
        for ((po, ocs), steps) in y.parts.iter().enumerate().zip(&part_steps) {
            let bias = self.bias_bind(ocs.clone());
            // Each step's weights, packed once: the ranges of positions share them.
            let weights: Vec<Bind> = steps
                .iter()
                .map(|st| {
                    let ics = x.parts[st.part].start + st.ic0;
                    const_bind(&self.pack_tiled(g, ics..ics + st.ics, ocs, st.block0, st.blocks))
                })
                .collect();
            for range in &ranges {
                let per_block = if tex {
                    range.len().next_multiple_of(WORKGROUP_SIZE as usize)
                } else {
                    per_block
                };
                // The (input part, first channel) staged last.
                let mut staged = None;
                for (st, weights) in steps.iter().zip(&weights) {
                    let st = *st;
                    if tex && staged != Some((st.part, st.ic0)) {
                        let sg = if flat_out { unflattened } else { g };
                        out.push(self.stage_launch(sg, &st, range, [flat_out, aligned]));
                        staged = Some((st.part, st.ic0));
                    }
                    if max_chunk.is_some() && staged != Some((st.part, st.ic0)) {
                        out.push(if window == Staged::Taps {
                            self.stage_taps_launch(g, &st)
                        } else {
                            self.stage_plain_launch(g, &st)
                        });
                        staged = Some((st.part, st.ic0));
                    }
                    out.push(self.tiled_launch(
                        g,
                        entry,
                        [aligned, out4, (flat || flat_out) && !out4],
                        (po, ocs),
                        &st,
                        weights,
                        (range, per_block, staged_as),
                        &bias,
                        &scratch,
                    ));
                }
            }
        }
        Ok(out)
    }

    /// How a window entry (the tiled kernels but `main_k1`) stages its input, and the
    /// input channels a launch then stages: as many as `stage_texels` holds; `None`
    /// when staging is off or not one channel fits. With f16 partial sums (`partial`)
    /// only where that adds no chunks: each chunk of each block is a launch with its
    /// own 64 KiB weight array, and an f16 conv's blocks cannot share a launch (one
    /// block's partial sums at a time), which took `full` in f16 over its 256 MiB.
    fn window_staging(
        &self,
        g: &Geom,
        entry: &str,
        aligned: bool,
        partial: bool,
    ) -> Option<(Staged, usize)> {
        if entry == "main_k1" || !staging() {
            return None;
        }
        // Channels a chunk staged `how` holds, the chunks that makes, and whether it
        // stages at all.
        let weight_chunk = g.ic.min(TILE_WEIGHTS / (TILE_OC * g.taps()));
        let fit = |how| self.stage_texels / (Self::staged_texels(g, how, 1) as usize).max(1);
        let chunks = |n: usize| g.ic.div_ceil(n.clamp(1, weight_chunk));
        let stages = |n: usize| n > 0 && (!partial || n >= weight_chunk);
        // By taps where rows are not read as aligned vec4s (those take 3 fetches a row
        // of a width-3 window either way, and by taps the input takes 1.5-3x the
        // texels: a `full` voxel stride-2 conv measured 1.6 s plain, 2.0 s by taps),
        // unless it adds chunks: each chunk adds onto the whole output again (the
        // stem's 3 channels would take 3). An image stride-2 conv: 232 ms plain, 163 ms
        // by taps.
        let taps = self.stage_by_taps.unwrap_or_else(|| {
            let (t, p) = (fit(Staged::Taps), fit(Staged::Plain));
            !aligned && stages(t) && chunks(t) <= chunks(p)
        });
        let how = if taps { Staged::Taps } else { Staged::Plain };
        let n = fit(how);
        stages(n).then_some((how, n))
    }

    /// Texels of `ics` input channels staged `how` (a window entry's).
    fn staged_texels(g: &Geom, how: Staged, ics: usize) -> u64 {
        let plane: usize = g.i.iter().product();
        match how {
            Staged::Plain => (ics * plane).div_ceil(4) as u64,
            Staged::Taps => (ics * g.i[0] * g.i[1] * g.k[2] * g.o[2].div_ceil(4)) as u64,
            Staged::No | Staged::Columns => 0,
        }
    }

    /// conv_stage.wgsl `main_taps`: step `st`'s input channels by kernel taps into the
    /// scratch texture.
    fn stage_taps_launch(&self, g: &Geom, st: &TiledStep) -> Launch {
        let texels = Self::staged_texels(g, Staged::Taps, st.ics);
        let params = StageParams {
            g: conv_geom(g, st.ics, g.oc),
            ic0: st.ic0 as u32,
            ics: st.ics as u32,
            s0: 0,
            ns: 0,
        };
        let input = Bind::Input {
            input: 0,
            part: st.part,
        };
        Launch::new("conv_stage.wgsl", "main_taps", &params)
            .bind(input.clone())
            .bind(Bind::Scratch {
                tex: ScratchTex::First,
                texels,
                write: true,
            })
            .bind(input)
            .threads(texels)
    }

    /// stage_rows.wgsl: step `st`'s input planes into the scratch texture.
    fn stage_plain_launch(&self, g: &Geom, st: &TiledStep) -> Launch {
        let plane: usize = g.i.iter().product();
        stage_rows(0, st.part, [st.ics, plane, plane, st.ic0 * plane]).0
    }

    /// conv_stage.wgsl: the input channels of step `st` at the positions `range`
    /// into the scratch texture; `flat_out`: columns of the flattened output positions
    /// of a strided conv of geometry `g`; `aligned`: main_k1's input rows are aligned
    /// vec4s (the schedule's `ALIGNED`: flattened, positions a multiple of 4).
    fn stage_launch(
        &self,
        g: &Geom,
        st: &TiledStep,
        range: &Range<usize>,
        [flat_out, aligned]: [bool; 2],
    ) -> Launch {
        let params = StageParams {
            g: conv_geom(g, st.ics, g.oc),
            ic0: st.ic0 as u32,
            ics: st.ics as u32,
            s0: range.start as u32,
            ns: range.len() as u32,
        };
        // Aligned rows: a column's 4 inputs are one aligned vec4 (one load instead of
        // 4, each a loop over the lanes on llvmpipe: 64 -> 256 channels at 93 x 304
        // positions, 25-34 -> 20 ms). Where rows start inside a vec4, two vec4 loads
        // and a shift measured slower than 4 single loads (26 -> 33 ms at 93 x 305).
        debug_assert!(!(aligned && flat_out));
        let input = Bind::Input {
            input: 0,
            part: st.part,
        };
        Launch::new("conv_stage.wgsl", "main", &params)
            .bind(input.clone())
            .bind(Bind::Scratch {
                tex: ScratchTex::First,
                texels: (st.ics * range.len()) as u64,
                write: true,
            })
            .bind(input)
            .constant("FLAT_OUT", flat_out as u8 as f64)
            .constant("ALIGNED_ROWS", aligned as u8 as f64)
            .threads((st.ics * range.len()) as u64)
    }

    /// One launch of conv_tiled.wgsl `entry` with its overrides `[ALIGNED, OUT4,
    /// SHIFT4]` (SHIFT4: a flattened 1x1 conv whose positions are no multiple of 4,
    /// so that each output row starts inside a vec4): step `st` (its packed `weights`) of
    /// output part `po` (channels `ocs`) over the positions `range`, `per_block`
    /// threads a block, reading the input as `staged`.
    #[allow(clippy::too_many_arguments)]
    fn tiled_launch(
        &self,
        g: &Geom,
        entry: &'static str,
        [aligned, out4, shift4]: [bool; 3],
        (po, ocs): (usize, &Range<usize>),
        st: &TiledStep,
        weights: &Bind,
        (range, per_block, staged): (&Range<usize>, usize, Staged),
        bias: &Bind,
        scratch: &Bind,
    ) -> Launch {
        let partial = self.out == DType::F16;
        let params = TiledParams {
            g: conv_geom(g, st.ics, ocs.len()),
            oc0: (st.block0 * TILE_OC) as u32,
            ic0: st.ic0 as u32,
            blocks: st.blocks as u32,
            per_block: per_block as u32,
            epilogue: self.epilogue(st.first, st.last),
            partial: partial as u32,
            s0: range.start as u32,
            ns: range.len() as u32,
        };
        // vec4 stores where the rows allow them and the launch does not step
        // through the f32 scratch (an f16 output's launches but a lone one).
        // The output and residual are then bound only as vec4s: WebGPU forbids
        // a writable binding that aliases another.
        let whole = !partial || (st.first && st.last);
        let vec_store = out4 && whole;
        let shifted = shift4 && whole;
        let bound = (
            Bind::Output {
                output: 0,
                part: po,
            },
            self.residual_bind(po),
        );
        let ((y, res), (y4, res4)) = if vec_store || shifted {
            ((unused(), unused()), bound)
        } else {
            (bound, (unused(), unused()))
        };
        Launch::new("conv_tiled.wgsl", entry, &params)
            .bind(Bind::Input {
                input: 0,
                part: st.part,
            })
            .bind(weights.clone())
            .bind(bias.clone())
            .bind(res)
            .bind(y)
            .bind(Bind::Input {
                input: 0,
                part: st.part,
            })
            .bind(scratch.clone())
            .bind(y4)
            .bind(res4)
            .bind(Bind::Scratch {
                tex: ScratchTex::First,
                texels: if staged == Staged::Columns {
                    (st.ics * range.len()) as u64
                } else {
                    Self::staged_texels(g, staged, st.ics)
                },
                write: false,
            })
            .constant("ALIGNED", aligned as u8 as f64)
            .constant("OUT4", vec_store as u8 as f64)
            .constant("SHIFT4", shifted as u8 as f64)
            .constant("TEX", (staged == Staged::Columns) as u8 as f64)
            .constant("TEX_PLAIN", (staged == Staged::Plain) as u8 as f64)
            .constant("TEX_TAPS", (staged == Staged::Taps) as u8 as f64)
            .threads((st.blocks * per_block) as u64)
    }
}
