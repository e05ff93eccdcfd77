//! The voxel head and Gaussian splatting in one pass (SPEC §4.5), one thread per
//! output voxel:
//! `V_voxel = linear(LayerNorm(up_u(F_fused)))` — the upsampled features exist only in
//! the thread's registers, never as a tensor — plus
//! `V_gauss = sum_i alpha_i exp(-q_i / 2) sum_j F_exp[i, n, j] Y_j(dir_i)` over the
//! Gaussians whose 3-sigma cube holds the voxel centre, in anchor order; the label is
//! the first maximum of `V_voxel + V_gauss`.
//!
//! Gaussians are binned first into 8^3-voxel tiles (a superset of the cube per
//! tile, anchor order kept), so each voxel visits only its tile's list. No float
//! atomics: every voxel sums its own contributions in a fixed order.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::gaussian::GAUSSIAN_LEN;
use super::launch::{
    const_f32, stage_row_quads, stage_rows, stage_rows_at, Bind, DeviceCaps, Launch, ScratchTex,
    TensorDesc, STAGE_TEXELS, UNIFORM_ARRAY_FLOATS,
};
use super::sh::{rotation, sh_basis_into};
use super::upsample::{blend, source};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

mod lanes;

/// Output voxels per tile edge of the Gaussian bins.
pub const TILE: usize = 8;
/// Largest channel count and class count the kernel's registers hold.
pub const MAX_CHANNELS: usize = 256;
pub const MAX_CLASSES: usize = 32;

/// Words of head_bin.wgsl's scratch: the Gaussian table `[K, 16]`, then per tile a
/// count and up to K Gaussian indices.
fn bins_len(tiles: [usize; 3], k: usize) -> usize {
    k * 16 + tiles[0] * tiles[1] * tiles[2] * (k + 1)
}

#[derive(Clone, Debug)]
pub struct HeadSplat {
    pub upsample: usize,
    pub sh_degree: usize,
    pub classes: usize,
    pub norm_weight: Vec<f32>,
    pub norm_bias: Vec<f32>,
    pub eps: f32,
    /// `[N, C]` row-major.
    pub linear_weight: Arc<Vec<f32>>,
    pub linear_bias: Vec<f32>,
    /// Add the Gaussians' logits (off: V_voxel alone, for ablations).
    pub with_gaussians: bool,
    /// Also output V_voxel and V_gauss `[N, Xo, Yo, Zo]` (tests, debugging).
    pub keep_logits: bool,
    /// The GPU head reads F_fused from the scratch texture, staged in x-slabs of at
    /// most this many floats ([`x_slabs`]; [`STAGE_FLOATS`] by default, 0 with
    /// `SPHERE_NO_STAGING=1`); 0: from storage.
    pub stage_floats: usize,
}

/// The uniform of both passes (shaders/head_params.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    /// F_fused's `[C, X, Y, Z]`.
    fused: [u32; 4],
    upsample: u32,
    classes: u32,
    degree: u32,
    gaussians: u32,
    tiles: [u32; 3],
    eps: f32,
    with_gaussians: u32,
    keep_logits: u32,
    /// head.wgsl's blocks per axis and their (and the tiles') offset.
    blocks: [u32; 3],
    offset: u32,
    /// head.wgsl's launch: blocks `bx0..bx0 + nbx` along x, and the x-slices of
    /// F_fused staged in the scratch texture, `sx` from `fx0` (`TEX`).
    bx0: u32,
    nbx: u32,
    fx0: u32,
    sx: u32,
    /// With `FTEX`: F_exp staged in the scratch texture from this texel on.
    goff: u32,
    _pad: [u32; 3],
}

/// The most floats of F_fused the head stages in the scratch texture at once
/// ([`STAGE_TEXELS`], 12 MiB): `full`'s 128 x 128 x 128 x 16 go in 14 x-slabs of at most
/// 12 slices.
pub const STAGE_FLOATS: usize = 4 * STAGE_TEXELS;

/// Runs of whole blocks along x, each with the x-slices of F (`n` of them) its
/// trilinear taps read, at most `max_slices` a run, as `(bx0, nbx, fx0, sx)`; `None`
/// if a single block's taps need more. `dim` blocks of `bn` output voxels from offset
/// `o` cover `out` voxels upsampled by `u`. The taps are widened by one slice on
/// each side (clamped): the kernel's f32 division may round differently from the
/// host's.
pub fn x_slabs(
    dim: usize,
    bn: usize,
    o: usize,
    out: usize,
    u: usize,
    n: usize,
    max_slices: usize,
) -> Option<Vec<(usize, usize, usize, usize)>> {
    let range = |b0: usize, b1: usize| {
        let lo = (b0 * bn).saturating_sub(o).min(out - 1);
        let hi = ((b1 * bn + bn - 1).saturating_sub(o)).min(out - 1);
        let f0 = source(lo, u, n).0.saturating_sub(1);
        let f1 = (source(hi, u, n).1 + 1).min(n - 1);
        (f0, f1 + 1 - f0)
    };
    let mut slabs = Vec::new();
    let mut b0 = 0;
    while b0 < dim {
        if range(b0, b0).1 > max_slices {
            return None;
        }
        let mut b1 = b0;
        while b1 + 1 < dim && range(b0, b1 + 1).1 <= max_slices {
            b1 += 1;
        }
        let (f0, sx) = range(b0, b1);
        slabs.push((b0, b1 + 1 - b0, f0, sx));
        b0 = b1 + 1;
    }
    Some(slabs)
}

/// Whether head.wgsl reads F_fused's staged slab four channels a texel (`TEX4`,
/// [`stage_row_quads`]): where its `channels` come in fours.
fn quads(channels: usize) -> bool {
    channels.is_multiple_of(4)
}

/// One output x-plane's results: labels `[Yo * Zo]`, logits `[N, Yo * Zo]`.
struct PlaneOut {
    labels: Vec<u32>,
    v_voxel: Vec<f32>,
    v_gauss: Vec<f32>,
}

impl PlaneOut {
    /// A plane of `plane` voxels and `classes` logits each, the logits only if `keep`
    /// (they are outputs only then).
    fn new(plane: usize, classes: usize, keep: bool) -> Self {
        let logits = if keep { classes * plane } else { 0 };
        Self {
            labels: vec![0u32; plane],
            v_voxel: vec![0.0f32; logits],
            v_gauss: vec![0.0f32; logits],
        }
    }

    /// Voxel `idx`'s results from its V_gauss `gsum[N]` and V_voxel `logit(n)`: the
    /// label is the first maximum of V_voxel + V_gauss; the logits are kept if `keep`.
    fn put(&mut self, idx: usize, keep: bool, gsum: &[f32], mut logit: impl FnMut(usize) -> f32) {
        let plane = self.labels.len();
        let mut best = 0;
        let mut best_v = f32::NEG_INFINITY;
        for (n, &gn) in gsum.iter().enumerate() {
            let v = logit(n);
            if keep {
                self.v_voxel[n * plane + idx] = v;
                self.v_gauss[n * plane + idx] = gn;
            }
            let total = v + gn;
            if n == 0 || total > best_v {
                best = n;
                best_v = total;
            }
        }
        self.labels[idx] = best as u32;
    }
}

/// The tiles per axis of an output grid `out` upsampled by `u` (tile `t` holds the
/// voxels `t * TILE - o .. (t + 1) * TILE - o` of offset `o`, see [`Blocks`]).
fn tiles(out: [usize; 3], u: usize) -> [usize; 3] {
    let o = Blocks::offset(u);
    out.map(|n| (n + o).div_ceil(TILE))
}

/// How head.wgsl hands output voxels to threads: blocks of 1 or 2 voxels along each
/// axis, so that a block's voxels read the same 8 trilinear taps and the same tile of
/// Gaussians (one load serves them all: the loads are what the kernel waits on).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Blocks {
    /// Voxels per block along x, y, z.
    pub dims: [usize; 3],
    /// Block (and tile) `b` starts at output index `b * dims - offset`.
    pub offset: usize,
}

impl Blocks {
    /// head.wgsl's MAX_V, MAX_HV, MAX_VN and MAX_VJ: the voxels of a block, and its
    /// channel, class and SH coefficient values. Larger arrays would share more
    /// loads, but llvmpipe's compile time grows about with the square of a kernel's
    /// private arrays (measured on `small`: 1408 floats 27 s, 640 floats 7 s, 560
    /// floats 4.7 s, the one-voxel kernel's 304 2.3 s).
    ///
    /// The channel values are at most 128 (they were 256): with more, Mesa no longer
    /// unrolls the loops over them, and every access to the features becomes a
    /// per-lane memory access. `small`'s head took 0.66-0.70 s with 2 x 2 blocks
    /// against 1.31-1.34 s with 2 x 2 x 2 (without Gaussians, 1 thread); `full`'s
    /// 5.74-5.85 s with one voxel a thread against 6.66 s with pairs (2026-12-24).
    const VOXELS: usize = 8;
    const CHANNEL_REGISTERS: usize = 128;
    const CLASS_REGISTERS: usize = 160;
    const COEFF_REGISTERS: usize = 32;

    /// Voxels `2m - o` and `2m + 1 - o` of an axis upsampled by an even `u` read the
    /// same taps where `o = (u / 2) % 2`: the lower tap steps from `j - 1` to `j`
    /// between voxels `u j + u/2 - 1` and `u j + u/2` (where `(d + 0.5) / u - 0.5`
    /// passes `j`), and a pair straddles that step only when `u/2 - 1 + o` is even.
    /// Odd `u`: no pairs, offset 0.
    pub fn offset(u: usize) -> usize {
        if u.is_multiple_of(2) {
            (u / 2) % 2
        } else {
            0
        }
    }

    /// Pairs along z, then y, then x while the block's voxels fit head.wgsl's
    /// register arrays: `channels`, `classes` and `coeffs` values a voxel.
    pub fn new(u: usize, channels: usize, classes: usize, coeffs: usize) -> Self {
        let mut dims = [1; 3];
        if u.is_multiple_of(2) {
            for axis in [2, 1, 0] {
                let pair: usize = 2 * dims.iter().product::<usize>();
                if pair <= Self::VOXELS
                    && channels * pair <= Self::CHANNEL_REGISTERS
                    && classes * pair <= Self::CLASS_REGISTERS
                    && coeffs * pair <= Self::COEFF_REGISTERS
                {
                    dims[axis] = 2;
                }
            }
        }
        Self {
            dims,
            offset: Self::offset(u),
        }
    }

    /// Blocks per axis covering `out`.
    pub fn counts(&self, out: [usize; 3]) -> [usize; 3] {
        [0, 1, 2].map(|a| (out[a] + self.offset).div_ceil(self.dims[a]))
    }
}

impl HeadSplat {
    /// head.wgsl over the blocks `params` names, `hw` its uniform array; `texels`:
    /// reading F_fused's slab from the scratch texture (`TEX`), and F_exp there too
    /// with `f_exp_tex` (`FTEX`).
    fn main_launch(
        &self,
        params: &Params,
        f: &[usize],
        blocks: &Blocks,
        hw: &Bind,
        texels: Option<u64>,
        f_exp_tex: bool,
    ) -> Launch {
        let nb = [params.nbx, params.blocks[1], params.blocks[2]].map(|v| v as usize);
        let logits = |o: usize| Bind::output_or_unused(self.keep_logits, o, 0);
        Launch::new("head.wgsl", "main", params)
            .constant("CH", f[0] as f64)
            .constant("NC", self.classes as f64)
            .constant("JN", self.coeffs() as f64)
            .constant("DEG", self.sh_degree as f64)
            .constant("BX", blocks.dims[0] as f64)
            .constant("BY", blocks.dims[1] as f64)
            .constant("BZ", blocks.dims[2] as f64)
            .bind(Bind::Input { input: 0, part: 0 })
            .bind(Bind::Output { output: 1, part: 0 })
            .bind(Bind::Output { output: 1, part: 0 })
            .bind(Bind::Input { input: 2, part: 0 })
            .bind(hw.clone())
            .bind(Bind::Output { output: 0, part: 0 })
            .bind(logits(2))
            .bind(logits(3))
            .bind(Bind::Input { input: 2, part: 0 })
            .bind(Bind::Scratch {
                tex: ScratchTex::First,
                texels: texels.unwrap_or(0),
                write: false,
            })
            .constant("TEX", texels.is_some() as u8 as f64)
            .constant("TEX4", (texels.is_some() && quads(f[0])) as u8 as f64)
            .constant("FTEX", f_exp_tex as u8 as f64)
            .threads((nb[0] * nb[1] * nb[2]) as u64)
    }

    fn coeffs(&self) -> usize {
        (self.sh_degree + 1) * (self.sh_degree + 1)
    }

    /// CPU reference: every output voxel in order, every Gaussian tested.
    pub fn reference(&self, f: &HostTensor, g: &HostTensor, e: &HostTensor) -> Vec<HostTensor> {
        self.cpu_planes(f, g, e, 1, false)
    }

    fn cpu_planes(
        &self,
        f: &HostTensor,
        g: &HostTensor,
        e: &HostTensor,
        threads: usize,
        fast: bool,
    ) -> Vec<HostTensor> {
        let (x_n, y_n, z_n) = (f.shape[1], f.shape[2], f.shape[3]);
        let u = self.upsample;
        let (xo, yo, zo) = (x_n * u, y_n * u, z_n * u);
        let (n_n, k_n) = (self.classes, g.shape[0]);
        let (v_n, plane) = (xo * yo * zo, yo * zo);
        let gv = g.as_f32();
        // The fast path's per-Gaussian rotations (the reference recomputes them).
        let rot = if fast {
            lanes::rotations(g)
        } else {
            Vec::new()
        };
        let rot = &rot;
        let mut planes: Vec<Option<PlaneOut>> = (0..xo).map(|_| None).collect();
        let per = xo.div_ceil(threads.max(1));
        std::thread::scope(|scope| {
            for (t, chunk) in planes.chunks_mut(per).enumerate() {
                scope.spawn(move || {
                    for (i, slot) in chunk.iter_mut().enumerate() {
                        let a = t * per + i;
                        let cx = (a as f32 + 0.5) / u as f32;
                        let list: Vec<usize> = (0..k_n)
                            .filter(|&k| {
                                let p = &gv[k * GAUSSIAN_LEN..(k + 1) * GAUSSIAN_LEN];
                                !fast || (cx - p[0]).abs() <= 3.0 * p[3].max(p[4]).max(p[5])
                            })
                            .collect();
                        *slot = Some(if fast {
                            lanes::plane(self, [f, g, e], a, &list, rot)
                        } else {
                            self.plane(f, g, e, a, &list)
                        });
                    }
                });
            }
        });
        let mut labels = vec![0u32; v_n];
        let keep = self.keep_logits;
        let mut v_voxel = vec![0.0f32; if keep { n_n * v_n } else { 0 }];
        let mut v_gauss = vec![0.0f32; if keep { n_n * v_n } else { 0 }];
        for (a, p) in planes.into_iter().enumerate() {
            let p = p.expect("every plane computed");
            labels[a * plane..(a + 1) * plane].copy_from_slice(&p.labels);
            for n in (0..n_n).filter(|_| keep) {
                let dst = n * v_n + a * plane;
                v_voxel[dst..dst + plane].copy_from_slice(&p.v_voxel[n * plane..(n + 1) * plane]);
                v_gauss[dst..dst + plane].copy_from_slice(&p.v_gauss[n * plane..(n + 1) * plane]);
            }
        }
        let t = tiles([xo, yo, zo], self.upsample);
        let mut out = vec![
            HostTensor::u32(&[xo, yo, zo], labels),
            HostTensor::zeros(&[bins_len(t, k_n)], DType::U32),
        ];
        if self.keep_logits {
            out.push(HostTensor::f32(&[n_n, xo, yo, zo], v_voxel));
            out.push(HostTensor::f32(&[n_n, xo, yo, zo], v_gauss));
        }
        out
    }

    /// Output x-plane `a`, with the Gaussians `list` (in anchor order).
    fn plane(
        &self,
        f: &HostTensor,
        g: &HostTensor,
        e: &HostTensor,
        a: usize,
        list: &[usize],
    ) -> PlaneOut {
        let (c_n, x_n, y_n, z_n) = (f.shape[0], f.shape[1], f.shape[2], f.shape[3]);
        let u = self.upsample;
        let (yo, zo) = (y_n * u, z_n * u);
        let (n_n, j_n) = (self.classes, self.coeffs());
        let (plane, keep) = (yo * zo, self.keep_logits);
        let (fv, gv, ev) = (f.as_f32(), g.as_f32(), e.as_f32());
        let at = |c: usize, i: usize, j: usize, k: usize| fv[((c * x_n + i) * y_n + j) * z_n + k];
        let mut out = PlaneOut::new(plane, n_n, keep);
        let mut feat = vec![0.0f32; c_n];
        let tx = source(a, u, x_n);
        let mut gsum = vec![0.0f32; n_n];
        let mut column: Vec<usize> = Vec::with_capacity(list.len());
        for b in 0..yo {
            let ty = source(b, u, y_n);
            // The Gaussians whose cube spans this column's y (splat_one's own test on
            // that axis, so the sums keep their terms and order).
            let cy = (b as f32 + 0.5) / u as f32;
            column.clear();
            column.extend(list.iter().copied().filter(|&k| {
                let p = &gv[k * GAUSSIAN_LEN..(k + 1) * GAUSSIAN_LEN];
                let outside = (cy - p[1]).abs() > 3.0 * p[3].max(p[4]).max(p[5]);
                !outside
            }));
            for d in 0..zo {
                let tz = source(d, u, z_n);
                for (c, h) in feat.iter_mut().enumerate() {
                    *h = blend(|i, j, k| at(c, i, j, k), tx, ty, tz);
                }
                let mean = feat.iter().sum::<f32>() / c_n as f32;
                let var = feat.iter().map(|h| (h - mean) * (h - mean)).sum::<f32>() / c_n as f32;
                let inv = 1.0 / (var + self.eps).sqrt();
                for (c, h) in feat.iter_mut().enumerate() {
                    *h = (*h - mean) * inv * self.norm_weight[c] + self.norm_bias[c];
                }
                let idx = b * zo + d;
                let centre = [
                    (a as f32 + 0.5) / u as f32,
                    (b as f32 + 0.5) / u as f32,
                    (d as f32 + 0.5) / u as f32,
                ];
                gsum.fill(0.0);
                if self.with_gaussians {
                    for &i in &column {
                        let p = &gv[i * GAUSSIAN_LEN..(i + 1) * GAUSSIAN_LEN];
                        splat_one(
                            p,
                            &ev[i * n_n * j_n..(i + 1) * n_n * j_n],
                            centre,
                            self.sh_degree,
                            &mut gsum,
                        );
                    }
                }
                out.put(idx, keep, &gsum, |n| {
                    let w = &self.linear_weight[n * c_n..(n + 1) * c_n];
                    let mut s = 0.0f32;
                    for (wc, fc) in w.iter().zip(&feat) {
                        s += wc * fc;
                    }
                    s + self.linear_bias[n]
                });
            }
        }
        out
    }
}

impl OpKernel for HeadSplat {
    fn name(&self) -> &'static str {
        "head_splat"
    }
    fn arity(&self) -> usize {
        3
    }
    fn input_dtype(&self, i: usize) -> InputDtype {
        [InputDtype::F32OrF16, InputDtype::F32, InputDtype::F32][i]
    }

    /// Inputs: F_fused `[C, X, Y, Z]`, Gaussians `[K, 11]`, F_exp `[K, N * J]`.
    /// Outputs: labels `[Xo, Yo, Zo]` (u32), the Gaussian table and tile bins of
    /// head_bin.wgsl (u32 scratch, zeros from the CPU reference), and with
    /// `keep_logits` V_voxel and V_gauss.
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (f, g, e) = (ins[0].0, ins[1].0, ins[2].0);
        if f.len() != 4 {
            return op_err(format!("head takes F_fused [C, X, Y, Z], got {f:?}"));
        }
        let (c, n) = (f[0], self.classes);
        if c > MAX_CHANNELS || n > MAX_CLASSES || self.sh_degree > 3 {
            return op_err(format!(
                "head supports C <= {MAX_CHANNELS}, N <= {MAX_CLASSES}, L <= 3"
            ));
        }
        if self.norm_weight.len() != c
            || self.norm_bias.len() != c
            || self.linear_weight.len() != n * c
            || self.linear_bias.len() != n
        {
            return op_err("head LayerNorm / linear parameters do not match C and N");
        }
        if g.len() != 2 || g[1] != GAUSSIAN_LEN || e != [g[0], n * self.coeffs()] {
            return op_err(format!(
                "head takes Gaussians [K, 11] and F_exp [K, N*J], got {g:?} and {e:?}"
            ));
        }
        let out = [
            f[1] * self.upsample,
            f[2] * self.upsample,
            f[3] * self.upsample,
        ];
        let t = tiles(out, self.upsample);
        let mut v = vec![
            (out.to_vec(), DType::U32),
            (vec![bins_len(t, g[0])], DType::U32),
        ];
        if self.keep_logits {
            v.push((vec![n, out[0], out[1], out[2]], DType::F32));
            v.push((vec![n, out[0], out[1], out[2]], DType::F32));
        }
        Ok(v)
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        self.reference(ins[0], ins[1], ins[2])
    }

    /// The cpu backend: x-planes in parallel, each visiting only the Gaussians whose
    /// cube spans its x, z-rows as vector lanes (`lanes`; anchor order and every sum's
    /// order kept, so the results are the reference's bit for bit).
    fn cpu_fast(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let threads = super::fast::threads();
        self.cpu_planes(ins[0], ins[1], ins[2], threads, true)
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let (f, k) = (&ins[0].shape, ins[1].shape[0]);
        let u = self.upsample;
        let out = [f[1] * u, f[2] * u, f[3] * u];
        let t = tiles(out, u);
        let blocks = Blocks::new(u, f[0], self.classes, self.coeffs());
        let nb = blocks.counts(out);
        let params = Params {
            fused: ins[0].dims(),
            upsample: u as u32,
            classes: self.classes as u32,
            degree: self.sh_degree as u32,
            gaussians: k as u32,
            tiles: t.map(|v| v as u32),
            eps: self.eps,
            with_gaussians: self.with_gaussians as u32,
            keep_logits: self.keep_logits as u32,
            blocks: nb.map(|v| v as u32),
            offset: blocks.offset as u32,
            bx0: 0,
            nbx: nb[0] as u32,
            fx0: 0,
            sx: f[1] as u32,
            goff: 0,
            _pad: [0; 3],
        };
        // head.wgsl's uniform array: lin_w [N, C], norm_w [C], norm_b [C], lin_b [N]
        // (N * C + 2C + N <= 8736 floats at the largest C and N).
        let mut hw = Vec::with_capacity(UNIFORM_ARRAY_FLOATS);
        hw.extend_from_slice(&self.linear_weight);
        hw.extend_from_slice(&self.norm_weight);
        hw.extend_from_slice(&self.norm_bias);
        hw.extend_from_slice(&self.linear_bias);
        hw.resize(UNIFORM_ARRAY_FLOATS, 0.0);
        // One constant for every slab's launch (the executor uploads it once).
        let hw = const_f32(&hw);
        let bin = Launch::new("head_bin.wgsl", "bin", &params)
            .bind(Bind::Input { input: 1, part: 0 })
            .bind(Bind::Output { output: 1, part: 0 })
            .threads((t[0] * t[1] * t[2]).max(k) as u64);
        // F_fused staged in x-slabs in the scratch texture (one slab for `small`),
        // unless one block's taps would not fit. Where F_fused's channels and F_exp's
        // coefficients come in fours, F_exp is staged once after the largest slab
        // (FTEX): its rows are then texel fetches, not storage loads, which on
        // llvmpipe loop over the lanes (`small`'s head 1.08-1.11 s -> 0.91-0.92 s at 1
        // thread, `full`'s 7.2 -> 6.8 s).
        let slice = f[0] * f[2] * f[3];
        let f_exp_floats = k * self.classes * self.coeffs();
        let f_exp_tex = self.with_gaussians
            && quads(f[0])
            && self.coeffs().is_multiple_of(4)
            && f_exp_floats > 0
            && f_exp_floats < self.stage_floats;
        let budget = self.stage_floats - if f_exp_tex { f_exp_floats } else { 0 };
        let max_slices = budget / slice;
        let slabs = x_slabs(
            nb[0],
            blocks.dims[0],
            blocks.offset,
            out[0],
            u,
            f[1],
            max_slices,
        );
        let mut launches = vec![bin];
        let Some(slabs) = slabs else {
            launches.push(self.main_launch(&params, f, &blocks, &hw, None, false));
            return Ok(launches);
        };
        // F_exp after the texels of the largest slab.
        let widest = slabs.iter().map(|s| s.3).max().unwrap_or(0);
        let goff = (widest * slice).div_ceil(4) as u64;
        let f_exp_end = if f_exp_tex {
            let (stage, end) = stage_rows_at(2, 0, [1, f_exp_floats, 0, 0], goff);
            launches.push(stage);
            end
        } else {
            0
        };
        for (bx0, nbx, fx0, sx) in slabs {
            let p = Params {
                bx0: bx0 as u32,
                nbx: nbx as u32,
                fx0: fx0 as u32,
                sx: sx as u32,
                goff: goff as u32,
                ..params
            };
            let yz = f[2] * f[3];
            // Four channels a texel where the channels come in fours (TEX4).
            let rows = [f[0], sx * yz, f[1] * yz, fx0 * yz];
            let (stage, texels) = if quads(f[0]) {
                stage_row_quads(0, 0, rows)
            } else {
                stage_rows(0, 0, rows)
            };
            launches.push(stage);
            let texels = texels.max(f_exp_end);
            launches.push(self.main_launch(&p, f, &blocks, &hw, Some(texels), f_exp_tex));
        }
        Ok(launches)
    }

    /// Per output voxel: 8 taps per channel, LayerNorm, the N x C projection.
    fn flops(&self, ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        let n_out = outs[0].iter().product::<usize>() as u64;
        2 * n_out * (ins[0][0] * (8 + self.classes) + 3 * ins[0][0]) as u64
    }
}

/// Adds one Gaussian's contribution at `centre` (voxel units) to `acc[N]`.
pub fn splat_one(p: &[f32], f_exp: &[f32], centre: [f32; 3], degree: usize, acc: &mut [f32]) {
    splat_rotated(p, &rotation(&p[6..10]), f_exp, centre, degree, acc);
}

/// [`splat_one`] with the Gaussian's rotation matrix `r` given.
pub fn splat_rotated(
    p: &[f32],
    r: &[[f32; 3]; 3],
    f_exp: &[f32],
    centre: [f32; 3],
    degree: usize,
    acc: &mut [f32],
) {
    let (m, s, alpha) = (&p[0..3], &p[3..6], p[10]);
    let radius = 3.0 * s[0].max(s[1]).max(s[2]);
    let d = [centre[0] - m[0], centre[1] - m[1], centre[2] - m[2]];
    if d.iter().any(|v| v.abs() > radius) {
        return;
    }
    let mut qf = 0.0f32;
    for k in 0..3 {
        let rd = d[0] * r[0][k] + d[1] * r[1][k] + d[2] * r[2][k];
        let t = rd / s[k];
        qf += t * t;
    }
    let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
    let mut basis = [0.0f32; 16];
    let j_n = sh_basis_into([d[0] / norm, d[1] / norm, d[2] / norm], degree, &mut basis);
    let y = &basis[..j_n];
    let weight = alpha * (-0.5 * qf).exp();
    for (n, a) in acc.iter_mut().enumerate() {
        let mut v = 0.0f32;
        for j in 0..j_n {
            v += y[j] * f_exp[n * j_n + j];
        }
        *a += weight * v;
    }
}

#[cfg(test)]
mod tests {
    use super::{source, x_slabs, Blocks};

    /// The slabs cover every block once, in order, each within `max` slices and
    /// holding the taps of all its voxels (widened by one slice), at each upsampling
    /// factor; a slab narrower than one block's taps is refused.
    #[test]
    fn x_slabs_cover_the_blocks_and_their_taps() {
        for u in 1..=6 {
            for n in [1, 2, 5, 9, 16] {
                let out = n * u;
                let blocks = Blocks::new(u, 8, 4, 4);
                let (bn, o) = (blocks.dims[0], blocks.offset);
                let dim = blocks.counts([out, out, out])[0];
                for max in [5, 7, 40] {
                    let slabs = x_slabs(dim, bn, o, out, u, n, max).expect("5 slices hold a block");
                    let mut next = 0;
                    for &(b0, nb, f0, sx) in &slabs {
                        assert_eq!(b0, next, "u={u} n={n} max={max}: blocks in order");
                        assert!(nb > 0 && sx <= max && f0 + sx <= n);
                        for b in b0..b0 + nb {
                            for v in 0..bn {
                                let Some(d) = (b * bn + v).checked_sub(o).filter(|&d| d < out)
                                else {
                                    continue;
                                };
                                let (i0, i1, _) = source(d, u, n);
                                assert!(f0 <= i0 && i1 < f0 + sx, "u={u} n={n}: voxel {d}");
                            }
                        }
                        next = b0 + nb;
                    }
                    assert_eq!(next, dim);
                }
                if n >= 4 {
                    assert!(x_slabs(dim, bn, o, out, u, n, 1).is_none());
                }
            }
        }
    }

    /// Every voxel of every block reads the taps of the block's first voxel in the
    /// grid, at each upsampling factor and grid size (what head.wgsl relies on).
    #[test]
    fn the_voxels_of_a_block_share_their_taps() {
        for u in 1..=8 {
            let b = Blocks::new(u, 1, 1, 1);
            assert_eq!(
                b.dims,
                [if u.is_multiple_of(2) { 2 } else { 1 }; 3],
                "u={u}"
            );
            for n in 1..=12 {
                let out = n * u;
                let blocks = b.counts([out; 3])[2];
                let mut covered = 0;
                for blk in 0..blocks {
                    let start = (blk * b.dims[2]) as isize - b.offset as isize;
                    let voxels: Vec<usize> = (start..start + b.dims[2] as isize)
                        .filter(|d| (0..out as isize).contains(d))
                        .map(|d| d as usize)
                        .collect();
                    covered += voxels.len();
                    let first = source(voxels[0], u, n);
                    for &d in &voxels {
                        let (i0, i1, _) = source(d, u, n);
                        assert_eq!((i0, i1), (first.0, first.1), "u={u} n={n} voxel {d}");
                    }
                }
                assert_eq!(covered, out, "u={u} n={n}: every voxel in one block");
            }
        }
    }

    /// The register budget: `small` (32 channels, 20 classes, 4 coefficients) gets
    /// 2 x 2 blocks (y, z), `full` (128 channels) one voxel, 64 channels pairs along
    /// z, 16 channels (`tiny`) 2 x 2 x 2.
    #[test]
    fn blocks_fit_the_kernel_registers() {
        assert_eq!(Blocks::new(4, 32, 20, 4).dims, [1, 2, 2]);
        assert_eq!(Blocks::new(2, 128, 20, 4).dims, [1, 1, 1]);
        assert_eq!(Blocks::new(2, 64, 20, 4).dims, [1, 1, 2]);
        assert_eq!(Blocks::new(2, 16, 20, 4).dims, [2, 2, 2]);
        assert_eq!(Blocks::new(2, 256, 20, 4).dims, [1, 1, 1]);
        assert_eq!(Blocks::new(2, 16, 20, 16).dims, [1, 1, 2]);
        assert_eq!(Blocks::new(3, 16, 20, 4).dims, [1, 1, 1]);
    }
}
