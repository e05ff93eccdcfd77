//! Winograd convolutions on the GPU (the algorithm and its transforms: ops/winograd.rs).
//!
//! A convolution runs block by block of tiles, three kernels a block:
//! - shaders/winograd_input.wgsl: `V[ξ, ic, t]`, the input transform of every (input
//!   channel, 4 tiles), one launch per input part;
//! - the products `M[ξ, oc, t] = Σ_ic U[ξ, oc, ic] V[ξ, ic, t]`: with subgroups
//!   shaders/winograd_gemm.wgsl, conv_tiled.wgsl's 1x1 kernel with the transformed
//!   weights of (ξ, 16 output channels) pairs as its uniform array (one launch per ξ at
//!   128 channels, two with an f16-storage conv's f16 weights); without,
//!   shaders/winograd_gemm4.wgsl, groups of ξ a launch (all 144 at 128 channels);
//! - shaders/winograd_output.wgsl: the output transform and the conv's epilogue, one
//!   launch per output part.
//!
//! V and M are f32, one block of tiles each, in the executor's two scratch textures
//! (`Bind::Scratch`): the products read V and the output transform reads M by texel
//! fetches, which llvmpipe runs 3-4x faster than storage loads (the output transform
//! of `full`'s 128-channel conv: 2.3 s -> 0.96 s at one thread). M is written once, so
//! a pair's products are never summed over chunks of input channels: where its weights
//! overflow the subgroup GEMM's uniform array, winograd_gemm4.wgsl runs.
//! [`BLOCK_BYTES`] ([`BLOCK_BYTES_F16`] for an f16-storage conv, or the op's override)
//! bounds the larger, so the transforms stay in f32 and the device holds about twice
//! that more (a block has at least 4 tiles). The three kernels pass V and M through
//! memory: a kernel that kept them in workgroup memory would have to hold all 144 ξ of
//! its tiles for the output transform.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::schedule::{TILE_OC, TILE_WEIGHTS};
use super::{Conv, Geom};
use crate::ops::launch::{unused, Bind, DeviceCaps, Launch, ScratchTex, TensorDesc};
use crate::ops::winograd::{self, Axis, F1, F2, F4};
use crate::ops::{op_err, Launches};
use crate::tensor::DType;

/// The default bound of one block's V or M (f32 bytes). Small blocks cost time: one
/// 128-channel full-resolution conv alone took 16.0 s with 4 MiB blocks, 5.0-5.2 s with
/// 16 MiB and 3.7 s with 64 MiB. Not for the dispatches themselves (examples/load_bench:
/// under 20 µs each on llvmpipe) but because a GEMM workgroup then served one (ξ, 16
/// channels) pair: a block of 56 tiles (4 MiB) filled 14 of its 64 threads. A pair now
/// has whole subgroups, not a whole workgroup ([`DeviceCaps::subgroup_granule`]). In
/// the whole `full` network, 16 MiB blocks measured no slower (voxel branch 18.4-20.7 s
/// against 21.3-22.7 s with 64 MiB, two alternating pairs) and plan 49 MiB less.
pub const BLOCK_BYTES: usize = 16 << 20;

/// The default bound for an f16-storage conv, the memory-lean mode: V and M stay f32,
/// each in a scratch texture, and with 9 MiB blocks `full` plans 255.8 MiB in f16
/// (with 12 MiB: 258.8 MiB, over the 256 MiB the f16 mode is meant to fit; the first
/// texture stays at the 12 MiB of [`crate::ops::launch::STAGE_TEXELS`]). At 128
/// channels a 9 MiB block is 128 tiles, 32 vec4 columns: whole subgroups, no idle
/// lane, and its 128 -> 128 full-resolution conv measured no slower than with 12 MiB
/// (6.3-7.7 s against 7.0-11.1 s at one thread, alternated). Its subgroup GEMM takes
/// twice the weights a launch (f16).
pub const BLOCK_BYTES_F16: usize = 9 << 20;

/// Environment variable overriding [`BLOCK_BYTES`] and [`BLOCK_BYTES_F16`] for the ops
/// made after it is set, in MiB (a speed / memory trade-off, and for A/B runs).
pub const BLOCK_ENV: &str = "SPHERE_WINOGRAD_BLOCK_MIB";

/// The block bound `SPHERE_WINOGRAD_BLOCK_MIB` asks for, if any, read once. A value
/// [`parse_block_mib`] refuses is reported on stderr and ignored.
pub fn block_bytes_from_env() -> Option<usize> {
    static PARSED: std::sync::OnceLock<Option<usize>> = std::sync::OnceLock::new();
    *PARSED.get_or_init(|| {
        let v = std::env::var(BLOCK_ENV).ok()?;
        parse_block_mib(&v)
            .map_err(|e| eprintln!("sphere: ignoring {BLOCK_ENV}: {e}"))
            .ok()
    })
}

/// Bytes for a block bound given in whole MiB, 1 to 1024.
pub fn parse_block_mib(v: &str) -> Result<usize, String> {
    match v.trim().parse::<usize>() {
        Ok(mib @ 1..=1024) => Ok(mib << 20),
        _ => Err(format!("{v:?} is not a whole number of MiB from 1 to 1024")),
    }
}

/// The fewest input and output channels for which the GPU runs Winograd by default. On
/// llvmpipe a 3D tile cost about 1.2 µs per input channel (input transform), 0.9 µs
/// per output channel (output transform) and 11 ns per channel pair (products), the
/// direct kernel 70 ns per pair, when this was 64 (`small`'s 32 channels were slower
/// then: 379 against 302 ms for the voxel branch). Since the transforms moved to
/// texel fetches and stores, `small`'s 32 pay: one 32 -> 32 conv on 64 x 64 x 8
/// 232-242 ms against 320-357 ms direct, its voxel branch 556-629 ms against
/// 744-829 ms, its image encoder unchanged (1 thread, 2026-12-24); the demo's labels
/// stayed byte-identical. It costs `small` 28 MiB more planned device memory (30.8 ->
/// 58.5 MiB: the transformed weights and the scratch textures).
pub const MIN_CHANNELS: usize = 32;

/// How a convolution's tiles go through the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    pub axes: [Axis; 3],
    /// Transformed positions of a tile.
    pub n_xi: usize,
    /// Tiles per axis and in all.
    pub nt: [usize; 3],
    pub n_tiles: usize,
    /// Tiles per block (a multiple of 4: the products read V as vec4s), and the stride
    /// of V's and M's rows.
    pub block: usize,
    /// The input transform reads whole rows as vec4s (`ROWS` in
    /// shaders/winograd_input.wgsl): 3D, the last axis padded by 1 and a multiple of 8.
    pub rows: bool,
    /// The 3D output transform stores whole vec4s (winograd_output.wgsl `OUT4`).
    pub out4: bool,
}

impl Plan {
    /// The plan for `g` with blocks of at most `block_bytes` of V or M, or `None` where
    /// the kernels do not apply: the 3x3x3, 3x3 and 1x3x3 stride-1 convolutions
    /// ([`winograd::axes`] gives F(4,4,2) and 1 x F(4x4) for them), whatever the
    /// padding, with at least `min_channels` input and output channels.
    pub fn new(g: &Geom, block_bytes: usize, min_channels: usize) -> Option<Self> {
        if g.ic.min(g.oc) < min_channels {
            return None;
        }
        let axes = winograd::axes(g)?;
        if !(axes == [F4, F4, F2] || axes == [F1, F4, F4]) {
            return None;
        }
        let n_xi = winograd::positions(&axes);
        let nt = winograd::tiles(&axes, g.o);
        let n_tiles: usize = nt.iter().product();
        let per_tile = n_xi * g.ic.max(g.oc) * 4;
        let block = ((block_bytes / per_tile) / 4 * 4)
            .max(4)
            .min(n_tiles.next_multiple_of(4));
        let rows = axes[2] == F2 && g.p[2] == 1 && g.i[2].is_multiple_of(8);
        // 3D rows of whole vec4s: 4 tiles of 2 outputs along x (winograd_output.wgsl).
        let out4 = axes[2] == F2 && g.o[2].is_multiple_of(8);
        Some(Self {
            axes,
            n_xi,
            nt,
            n_tiles,
            block,
            rows,
            out4,
        })
    }

    /// Blocks of tiles.
    pub fn blocks(&self) -> usize {
        self.n_tiles.div_ceil(self.block)
    }

    /// The vec4 texels of V, `[ξ, ic, block / 4]`, in the executor's first scratch
    /// texture.
    pub fn v_texels(&self, g: &Geom) -> u64 {
        (self.n_xi * g.ic * self.block / 4) as u64
    }

    /// The vec4 texels of M, `[ξ, oc, block / 4]`, in the executor's second scratch
    /// texture.
    pub fn m_texels(&self, g: &Geom) -> u64 {
        (self.n_xi * g.oc * self.block / 4) as u64
    }

    fn alphas(&self) -> [(&'static str, f64); 3] {
        let a = self.axes.map(|a| a.alpha() as f64);
        [("AZ", a[0]), ("AY", a[1]), ("AX", a[2])]
    }
}

/// The uniform of winograd_input.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct InputParams {
    ic: u32,
    ic0: u32,
    ics: u32,
    t0: u32,
    i: [u32; 3],
    nb: u32,
    nt: [u32; 3],
    nb4: u32,
    p: [u32; 3],
    stride: u32,
}

/// The uniform of winograd_output.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct OutputParams {
    oc: u32,
    oc0: u32,
    ocs: u32,
    t0: u32,
    o: [u32; 3],
    nb: u32,
    nt: [u32; 3],
    stride: u32,
    relu: u32,
    residual: u32,
    _pad: [u32; 2],
}

/// The uniform of winograd_gemm.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GemmParams {
    ic: u32,
    oc: u32,
    stride4: u32,
    n4: u32,
    pair0: u32,
    n_ob: u32,
    blocks: u32,
    per_block: u32,
}

/// The uniform of winograd_gemm4.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Gemm4Params {
    ic: u32,
    oc: u32,
    oc4: u32,
    n_xi: u32,
    stride4: u32,
    n4: u32,
    xi0: u32,
    _pad: u32,
}

/// One launch of winograd_gemm.wgsl without its block: (ξ, 16-channel block) pairs
/// `pair0..pair0 + blocks` over all input channels, and their weights.
struct GemmStep {
    pair0: usize,
    blocks: usize,
    weights: Bind,
}

fn u32s<const N: usize>(v: [usize; N]) -> [u32; N] {
    v.map(|x| x as u32)
}

impl Conv {
    /// The GPU Winograd plan of this conv on input shape `x`, when it runs one.
    pub fn gpu_winograd(&self, x: &[usize]) -> Option<Plan> {
        if !self.winograd {
            return None;
        }
        Plan::new(
            &self.geom(x).ok()?,
            self.block_bytes(),
            self.winograd_min_channels,
        )
    }

    /// This op's bound on a block of transformed values.
    fn block_bytes(&self) -> usize {
        let default = if self.half_weights() {
            BLOCK_BYTES_F16
        } else {
            BLOCK_BYTES
        };
        self.winograd_block_bytes.unwrap_or(default)
    }

    /// The transformed weights `U[ξ][oc][ic]` (cached, shared with the cpu backend).
    fn transformed(&self, g: &Geom, plan: &Plan) -> &[f32] {
        let w = self.weight.as_f32();
        self.winograd_weights
            .get_or_init(|| winograd::transform_weights(w, g.oc, g.ic, g.k, &plan.axes))
    }

    /// Whether the transformed weights are stored as f16 on the device: those of an
    /// f16-storage conv (half the bytes; the products still sum in f32).
    fn half_weights(&self) -> bool {
        self.out == DType::F16
    }

    /// Weights a launch of winograd_gemm.wgsl holds in its uniform array:
    /// TILE_WEIGHTS f32 weights, or twice as many f16.
    fn gemm_capacity(&self) -> usize {
        TILE_WEIGHTS * if self.half_weights() { 2 } else { 1 }
    }

    /// Whether winograd_gemm.wgsl (subgroups) runs the products: the weights of one
    /// (ξ, 16 channels) pair, over all input channels, fit one launch's uniform array.
    /// M is written once, to a write-only texture, so a pair cannot be summed over
    /// chunks of input channels; beyond (over 1024 input channels in f32, never in the
    /// models) winograd_gemm4.wgsl runs, with its weights in a storage buffer.
    fn subgroup_gemm(&self, g: &Geom, caps: DeviceCaps) -> bool {
        caps.subgroups && g.ic * TILE_OC <= self.gemm_capacity()
    }

    /// winograd_gemm.wgsl's launches (one block's), their weights packed once.
    fn gemm_steps(&self, g: &Geom, plan: &Plan) -> Vec<GemmStep> {
        let u = self.transformed(g, plan);
        let n_ob = g.oc.div_ceil(TILE_OC);
        let pairs = plan.n_xi * n_ob;
        let capacity = self.gemm_capacity();
        let per_launch = capacity / (g.ic * TILE_OC);
        let mut steps = Vec::new();
        for pair0 in (0..pairs).step_by(per_launch) {
            let blocks = per_launch.min(pairs - pair0);
            let mut packed = vec![0.0f32; capacity];
            for j in 0..blocks {
                let (xi, ob) = ((pair0 + j) / n_ob, (pair0 + j) % n_ob);
                for ic in 0..g.ic {
                    for lo in 0..TILE_OC {
                        let oc = ob * TILE_OC + lo;
                        if oc < g.oc {
                            packed[(j * g.ic + ic) * TILE_OC + lo] =
                                u[(xi * g.oc + oc) * g.ic + ic];
                        }
                    }
                }
            }
            steps.push(GemmStep {
                pair0,
                blocks,
                weights: self.weight_bind(&packed),
            });
        }
        steps
    }

    /// winograd_gemm4.wgsl's launches (one block's): groups of ξ whose weights, `[ξ,
    /// ic, oc4]` vec4s of 4 output channels, stay within the block bound (one group of
    /// all 144 at 128 channels).
    fn gemm4_groups(&self, g: &Geom, plan: &Plan) -> Vec<(usize, usize, Bind)> {
        let u = self.transformed(g, plan);
        let oc4 = g.oc.div_ceil(4) * 4;
        let size = if self.half_weights() { 2 } else { 4 };
        let per_xi = (self.block_bytes() / (g.ic * oc4 * size)).max(1);
        let mut groups = Vec::new();
        for xi0 in (0..plan.n_xi).step_by(per_xi) {
            let n = per_xi.min(plan.n_xi - xi0);
            let mut packed = vec![0.0f32; n * g.ic * oc4];
            for lxi in 0..n {
                for oc in 0..g.oc {
                    for ic in 0..g.ic {
                        packed[(lxi * g.ic + ic) * oc4 + oc] =
                            u[((xi0 + lxi) * g.oc + oc) * g.ic + ic];
                    }
                }
            }
            groups.push((xi0, n, self.weight_bind(&packed)));
        }
        groups
    }

    /// Packed transformed weights as the kernels read them: f32, or f16 with
    /// [`Conv::half_weights`].
    fn weight_bind(&self, packed: &[f32]) -> Bind {
        if self.half_weights() {
            let h: Vec<u16> = packed
                .iter()
                .map(|&v| half::f16::from_f32(v).to_bits())
                .collect();
            Bind::Const(Arc::new(bytemuck::cast_slice(&h).to_vec()))
        } else {
            Bind::Const(Arc::new(bytemuck::cast_slice(packed).to_vec()))
        }
    }

    /// The launches of `plan` on input `ins[0]` (and the residual `ins[1]`) giving
    /// `outs[0]` = y; V lives in the executor's first scratch texture, M in its second.
    pub(super) fn winograd_launches(
        &self,
        g: &Geom,
        plan: &Plan,
        ins: &[TensorDesc],
        outs: &[TensorDesc],
        caps: DeviceCaps,
    ) -> Launches {
        let (x, y) = (&ins[0], &outs[0]);
        if self.residual && ins[1].parts != y.parts {
            return op_err(format!(
                "conv residual {:?} is stored in other parts than the output {:?}",
                ins[1].parts, y.parts
            ));
        }
        let in_place = y.over_input == Some(1);
        let half = self.half_weights();
        let scratch = |tex, texels, write| Bind::Scratch { tex, texels, write };
        let (v_texels, m_texels) = (plan.v_texels(g), plan.m_texels(g));
        let v_out = scratch(ScratchTex::First, v_texels, true);
        let v = scratch(ScratchTex::First, v_texels, false);
        let m_out = scratch(ScratchTex::Second, m_texels, true);
        let m = scratch(ScratchTex::Second, m_texels, false);
        let consts = plan.alphas();
        let stride = plan.block;
        let gemm = if self.subgroup_gemm(g, caps) {
            Ok(self.gemm_steps(g, plan))
        } else {
            Err(self.gemm4_groups(g, plan))
        };
        let biases: Vec<Bind> = y.parts.iter().map(|o| self.bias_bind(o.clone())).collect();
        let mut out = Vec::new();
        for b in 0..plan.blocks() {
            let t0 = b * plan.block;
            let nb = plan.block.min(plan.n_tiles - t0);
            let nb4 = nb.next_multiple_of(4);
            for (pi, ics) in x.parts.iter().enumerate() {
                let params = InputParams {
                    ic: g.ic as u32,
                    ic0: ics.start as u32,
                    ics: ics.len() as u32,
                    t0: t0 as u32,
                    i: u32s(g.i),
                    nb: nb as u32,
                    nt: u32s(plan.nt),
                    nb4: nb4 as u32,
                    p: u32s(g.p),
                    stride: stride as u32,
                };
                let l = Launch::new("winograd_input.wgsl", "main", &params)
                    .bind(Bind::Input { input: 0, part: pi })
                    .bind(v_out.clone())
                    .bind(Bind::Input { input: 0, part: pi })
                    .constant("ROWS", plan.rows as u8 as f64)
                    .threads((ics.len() * nb4 / 4) as u64);
                out.push(consts.iter().fold(l, |l, &(n, a)| l.constant(n, a)));
            }
            match &gemm {
                Ok(steps) => {
                    // Threads per pair: its vec4 columns, rounded up to whole subgroups
                    // (every lane of a subgroup takes its weights from the same pair),
                    // not to whole workgroups: a 16 MiB f32 block of `full` has 56
                    // columns, which left 8 of 64 threads idle when a workgroup served
                    // one pair.
                    let per_block = (nb4 / 4).next_multiple_of(caps.subgroup_granule() as usize);
                    for st in steps {
                        let params = GemmParams {
                            ic: g.ic as u32,
                            oc: g.oc as u32,
                            stride4: (stride / 4) as u32,
                            n4: (nb4 / 4) as u32,
                            pair0: st.pair0 as u32,
                            n_ob: g.oc.div_ceil(TILE_OC) as u32,
                            blocks: st.blocks as u32,
                            per_block: per_block as u32,
                        };
                        out.push(
                            Launch::new("winograd_gemm.wgsl", "main", &params)
                                .bind(v.clone())
                                .bind(st.weights.clone())
                                .bind(m_out.clone())
                                .constant("HALF_W", half as u8 as f64)
                                .threads((st.blocks * per_block) as u64),
                        );
                    }
                }
                Err(groups) => {
                    let oc4 = g.oc.div_ceil(4);
                    for (xi0, n, weights) in groups {
                        let params = Gemm4Params {
                            ic: g.ic as u32,
                            oc: g.oc as u32,
                            oc4: oc4 as u32,
                            n_xi: *n as u32,
                            stride4: (stride / 4) as u32,
                            n4: (nb4 / 4) as u32,
                            xi0: *xi0 as u32,
                            _pad: 0,
                        };
                        out.push(
                            Launch::new("winograd_gemm4.wgsl", "main", &params)
                                .bind(v.clone())
                                .bind(weights.clone())
                                .bind(m_out.clone())
                                .constant("HALF_U", half as u8 as f64)
                                .threads((n * oc4 * nb4 / 4) as u64),
                        );
                    }
                }
            }
            for (po, ocs) in y.parts.iter().enumerate() {
                let params = OutputParams {
                    oc: g.oc as u32,
                    oc0: ocs.start as u32,
                    ocs: ocs.len() as u32,
                    t0: t0 as u32,
                    o: u32s(g.o),
                    nb: nb as u32,
                    nt: u32s(plan.nt),
                    stride: stride as u32,
                    relu: self.relu as u32,
                    // 2: the output is stored over the residual, which is read from it.
                    residual: if in_place { 2 } else { self.residual as u32 },
                    _pad: [0; 2],
                };
                let res = Bind::input_or_unused(self.residual && !in_place, 1, po);
                // With OUT4 the output is bound only as vec4s (WebGPU forbids a writable
                // binding that aliases another), else only as scalars.
                let y = Bind::Output {
                    output: 0,
                    part: po,
                };
                let (y, y4) = if plan.out4 {
                    (unused(), y)
                } else {
                    (y, unused())
                };
                let l = Launch::new("winograd_output.wgsl", "main", &params)
                    .bind(m.clone())
                    .bind(biases[po].clone())
                    .bind(res.clone())
                    .bind(y)
                    .bind(res)
                    .bind(y4)
                    .constant("OUT4", plan.out4 as u8 as f64)
                    .threads((ocs.len() * nb.div_ceil(4)) as u64);
                out.push(consts.iter().fold(l, |l, &(n, a)| l.constant(n, a)));
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::parse_block_mib;

    #[test]
    fn block_sizes_are_whole_mib_from_1_to_1024() {
        assert_eq!(parse_block_mib("64"), Ok(64 << 20));
        assert_eq!(parse_block_mib(" 1 "), Ok(1 << 20));
        assert_eq!(parse_block_mib("1024"), Ok(1024 << 20));
        for bad in ["0", "1025", "16.5", "-4", "", "16MiB"] {
            let e = parse_block_mib(bad).unwrap_err();
            assert!(e.contains(&format!("{bad:?}")), "{e}");
        }
    }
}
