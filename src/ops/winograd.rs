//! Winograd minimal filtering (Lavin & Gray, "Fast Algorithms for Convolutional Neural
//! Networks", 2016) for the stride-1 convolutions whose kernel is 3 or 1 on every axis:
//! the 3x3x3 convolutions of the voxel branch and the 3x3 ones of the image encoder.
//!
//! Per axis, F(m, 3) computes m outputs of a 3-tap filter from α = m + 2 inputs with α
//! multiplications instead of 3m: `y = Aᵀ [(G g) ⊙ (Bᵀ d)]`. Over three axes the
//! transforms are applied axis by axis (a tensor product), so a tile of
//! `m_z x m_y x m_x` outputs costs `α_z α_y α_x` products per input and output channel,
//! and the sum over input channels becomes one matrix product per transformed position
//! ξ: `M_ξ[oc, tile] = U_ξ[oc, ic] V_ξ[ic, tile]`. An axis whose kernel is 1 (the depth
//! axis of a 2D convolution) keeps the identity (m = α = 1).
//!
//! Tiles: F(4, 3) on the first two axes of a 3D convolution and F(2, 3) on the last
//! (the grid's short Z axis): 144 products for 32 outputs against 864, 6x fewer; F(4, 3)
//! on both axes of a 2D one (36 for 16 against 144, 4x). The transforms are exact in
//! exact arithmetic; in f32 their rounding grows with the points ±2 of F(4, 3)
//! (tests/fast_cpu.rs states the measured error, about 1e-5 of the output's magnitude).
//!
//! This module holds the transforms (shared by the cpu backend and the WGSL launches,
//! which take the transformed weights) and the cpu backend's execution: tiles in blocks
//! that stay in cache, the input transform of a block, one GEMM per ξ, the output
//! transform with the conv's epilogue.

use super::conv::{Conv, Geom};
use super::fast::{self, SendPtr};
use crate::tensor::HostTensor;

/// Environment variable that turns the Winograd path off (both backends), for A/B runs.
pub const DISABLE_ENV: &str = "SPHERE_NO_WINOGRAD";

/// Whether Winograd convolutions are on (`SPHERE_NO_WINOGRAD` unset or `0`).
pub fn enabled() -> bool {
    std::env::var(DISABLE_ENV).map_or(true, |v| v.trim().is_empty() || v.trim() == "0")
}

/// A row-major matrix of `rows x cols` constants.
#[derive(Clone, Copy, Debug)]
pub struct Mat {
    pub rows: usize,
    pub cols: usize,
    pub v: &'static [f32],
}

/// One axis's algorithm: F(m, r) with α = m + r - 1 transformed positions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Axis {
    /// Outputs per tile along the axis.
    pub m: usize,
    /// Kernel taps along the axis (3, or 1 for the identity).
    pub r: usize,
}

pub const F1: Axis = Axis { m: 1, r: 1 };
pub const F2: Axis = Axis { m: 2, r: 3 };
pub const F4: Axis = Axis { m: 4, r: 3 };

const ONE: [f32; 1] = [1.0];

// F(2, 3), interpolation points 0, 1, -1, ∞.
#[rustfmt::skip]
const F2_BT: [f32; 16] = [
    1.0, 0.0, -1.0, 0.0,
    0.0, 1.0, 1.0, 0.0,
    0.0, -1.0, 1.0, 0.0,
    0.0, 1.0, 0.0, -1.0,
];
#[rustfmt::skip]
const F2_G: [f32; 12] = [
    1.0, 0.0, 0.0,
    0.5, 0.5, 0.5,
    0.5, -0.5, 0.5,
    0.0, 0.0, 1.0,
];
#[rustfmt::skip]
const F2_AT: [f32; 8] = [
    1.0, 1.0, 1.0, 0.0,
    0.0, 1.0, -1.0, -1.0,
];

// F(4, 3), interpolation points 0, 1, -1, 2, -2, ∞ (Lavin & Gray's matrices).
#[rustfmt::skip]
const F4_BT: [f32; 36] = [
    4.0, 0.0, -5.0, 0.0, 1.0, 0.0,
    0.0, -4.0, -4.0, 1.0, 1.0, 0.0,
    0.0, 4.0, -4.0, -1.0, 1.0, 0.0,
    0.0, -2.0, -1.0, 2.0, 1.0, 0.0,
    0.0, 2.0, -1.0, -2.0, 1.0, 0.0,
    0.0, 4.0, 0.0, -5.0, 0.0, 1.0,
];
#[rustfmt::skip]
const F4_G: [f32; 18] = [
    1.0 / 4.0, 0.0, 0.0,
    -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0,
    -1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0,
    1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0,
    1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0,
    0.0, 0.0, 1.0,
];
#[rustfmt::skip]
const F4_AT: [f32; 24] = [
    1.0, 1.0, 1.0, 1.0, 1.0, 0.0,
    0.0, 1.0, -1.0, 2.0, -2.0, 0.0,
    0.0, 1.0, 1.0, 4.0, 4.0, 0.0,
    0.0, 1.0, -1.0, 8.0, -8.0, 1.0,
];

const fn mat(rows: usize, cols: usize, v: &'static [f32]) -> Mat {
    Mat { rows, cols, v }
}

const IDENTITY: Mat = mat(1, 1, &ONE);

impl Axis {
    pub fn alpha(self) -> usize {
        self.m + self.r - 1
    }
    /// The input transform Bᵀ (α x α), the filter transform G (α x r) and the output
    /// transform Aᵀ (m x α); the identity for a 1-tap axis.
    fn transforms(self) -> [Mat; 3] {
        match (self.m, self.r) {
            (2, 3) => [mat(4, 4, &F2_BT), mat(4, 3, &F2_G), mat(2, 4, &F2_AT)],
            (4, 3) => [mat(6, 6, &F4_BT), mat(6, 3, &F4_G), mat(4, 6, &F4_AT)],
            _ => [IDENTITY; 3],
        }
    }
    /// Input transform Bᵀ, α x α.
    pub fn bt(self) -> Mat {
        self.transforms()[0]
    }
    /// Filter transform G, α x r.
    pub fn g(self) -> Mat {
        self.transforms()[1]
    }
    /// Output transform Aᵀ, m x α.
    pub fn at(self) -> Mat {
        self.transforms()[2]
    }
}

/// The per-axis algorithms for a convolution, or `None` where Winograd does not apply
/// (a stride other than 1, a kernel axis other than 3 or 1, a 1x1 kernel).
pub fn axes(g: &Geom) -> Option<[Axis; 3]> {
    let applies = g.s == [1, 1, 1] && g.k.iter().all(|&k| k == 1 || k == 3) && g.k != [1, 1, 1];
    if !applies {
        return None;
    }
    // Measured on `full` (cpu backend, 2 threads) per 128^2 x 16 x 128-channel conv:
    // F(4,4,2) 0.77 s, F(4,4,4) 0.80 s, F(2,2,4) 0.98 s, F(2,2,2) 1.05 s (im2col 2.8 s);
    // the image encoder stage with F(4x4) 2.8 s, with F(2x2) 3.2 s.
    let three_d = g.k[0] == 3;
    let last = if three_d { F2 } else { F4 };
    Some([0, 1, 2].map(|a| match (g.k[a], a) {
        (1, _) => F1,
        (_, 2) => last,
        _ => F4,
    }))
}

/// Transformed positions of a tile (α_z α_y α_x).
pub fn positions(axes: &[Axis; 3]) -> usize {
    axes.iter().map(|a| a.alpha()).product()
}

/// Tiles along each axis for output dims `o`.
pub fn tiles(axes: &[Axis; 3], o: [usize; 3]) -> [usize; 3] {
    [0, 1, 2].map(|a| o[a].div_ceil(axes[a].m))
}

/// `dst = mat` applied along axis `axis` of `src` (dims `dims`, then `lanes` values per
/// element, innermost). `dst` gets dims with `dims[axis]` replaced by `mat.rows`.
fn apply_axis(src: &[f32], dims: [usize; 3], axis: usize, mat: Mat, lanes: usize, dst: &mut [f32]) {
    debug_assert_eq!(dims[axis], mat.cols);
    let outer: usize = dims[..axis].iter().product();
    let inner: usize = dims[axis + 1..].iter().product::<usize>() * lanes;
    for o in 0..outer {
        let s = &src[o * mat.cols * inner..(o + 1) * mat.cols * inner];
        let d = &mut dst[o * mat.rows * inner..(o + 1) * mat.rows * inner];
        for r in 0..mat.rows {
            let dr = &mut d[r * inner..(r + 1) * inner];
            dr.fill(0.0);
            for c in 0..mat.cols {
                let k = mat.v[r * mat.cols + c];
                if k == 0.0 {
                    continue;
                }
                let sc = &s[c * inner..(c + 1) * inner];
                if k == 1.0 {
                    dr.iter_mut().zip(sc).for_each(|(d, s)| *d += s);
                } else if k == -1.0 {
                    dr.iter_mut().zip(sc).for_each(|(d, s)| *d -= s);
                } else {
                    dr.iter_mut().zip(sc).for_each(|(d, s)| *d += k * s);
                }
            }
        }
    }
}

/// `mats[0] ⊗ mats[1] ⊗ mats[2]` applied to `src` (dims `dims`, `lanes` innermost),
/// last axis first; `a` and `b` are scratch, the result is returned (a slice of one of
/// them) with dims `[mats[0].rows, mats[1].rows, mats[2].rows]`.
fn apply3<'a>(
    src: &[f32],
    dims: [usize; 3],
    mats: [Mat; 3],
    lanes: usize,
    a: &'a mut Vec<f32>,
    b: &'a mut Vec<f32>,
) -> &'a [f32] {
    let d2 = [dims[0], dims[1], mats[2].rows];
    let d1 = [dims[0], mats[1].rows, mats[2].rows];
    let d0 = [mats[0].rows, mats[1].rows, mats[2].rows];
    let size = |d: [usize; 3]| d.iter().product::<usize>() * lanes;
    a.resize(size(d2), 0.0);
    apply_axis(src, dims, 2, mats[2], lanes, a);
    b.resize(size(d1), 0.0);
    apply_axis(a, d2, 1, mats[1], lanes, b);
    a.resize(size(d0), 0.0);
    apply_axis(b, d1, 0, mats[0], lanes, a);
    &a[..size(d0)]
}

/// The transformed weights `U[ξ][oc][ic] = (G_z ⊗ G_y ⊗ G_x) g[oc][ic]` for weights in
/// PyTorch layout `[OC, IC, kd, kh, kw]` (a 2D conv's `[OC, IC, kh, kw]` with kd = 1).
pub fn transform_weights(
    w: &[f32],
    oc: usize,
    ic: usize,
    k: [usize; 3],
    axes: &[Axis; 3],
) -> Vec<f32> {
    let taps: usize = k.iter().product();
    let n = positions(axes);
    let mats = axes.map(|a| a.g());
    let mut u = vec![0.0f32; n * oc * ic];
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for o in 0..oc {
        for i in 0..ic {
            let g = &w[(o * ic + i) * taps..(o * ic + i + 1) * taps];
            let t = apply3(g, k, mats, 1, &mut a, &mut b);
            for (xi, v) in t.iter().enumerate() {
                u[(xi * oc + o) * ic + i] = *v;
            }
        }
    }
    u
}

/// An op's transformed weights, computed on first use and shared by its clones (an
/// op's weights do not change once it is in a graph).
#[derive(Clone, Default)]
pub struct WeightCache(std::sync::Arc<std::sync::OnceLock<Vec<f32>>>);

impl std::fmt::Debug for WeightCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.0.get().is_some() {
            "filled"
        } else {
            "empty"
        };
        write!(f, "WeightCache({state})")
    }
}

impl WeightCache {
    /// The cached values, made by `make` the first time.
    pub fn get_or_init(&self, make: impl FnOnce() -> Vec<f32>) -> &[f32] {
        self.0.get_or_init(make)
    }
}

/// Transformed values of a tile block, in f32 values (16 MiB), which bounds the block.
const BLOCK_VALUES: usize = 4 << 20;

/// Tiles a transform's vector loops run over (a run of whole tile rows).
const RUN_TILES: usize = 512;

/// A run of whole tile rows: tiles `t..t + rows * nt[2]` of the flattened tile order
/// `(tz * nt[1] + ty) * nt[2] + tx`, at depth tile `tz` from row `ty`.
#[derive(Clone, Copy, Debug)]
struct Run {
    t: usize,
    tz: usize,
    ty: usize,
    rows: usize,
}

fn runs(nt: [usize; 3]) -> Vec<Run> {
    let per = (RUN_TILES / nt[2]).clamp(1, nt[1]);
    let mut out = Vec::new();
    for tz in 0..nt[0] {
        for ty in (0..nt[1]).step_by(per) {
            let t = (tz * nt[1] + ty) * nt[2];
            out.push(Run {
                t,
                tz,
                ty,
                rows: per.min(nt[1] - ty),
            });
        }
    }
    out
}

/// The cpu backend's Winograd convolution, same epilogue as the reference
/// (`y = relu(conv(x) + bias + residual)`), with `u` from [`transform_weights`].
///
/// The tiles go in blocks that bound the transformed values (`BLOCK_VALUES`); within a
/// block the transforms run as vector loops over runs of whole tile rows, split over
/// the threads by (channel, run), and the products as one GEMM per ξ.
pub fn conv(
    op: &Conv,
    axes: [Axis; 3],
    u: &[f32],
    x: &HostTensor,
    residual: Option<&HostTensor>,
) -> HostTensor {
    let g = op.geom(&x.shape).expect("shape checked by the graph");
    let out_shape = op.out_shape(&x.shape).expect("checked");
    let n_xi = positions(&axes);
    let nt = tiles(&axes, g.o);
    let n_tiles: usize = nt.iter().product();
    let all = runs(nt);
    let block_tiles = BLOCK_VALUES / (n_xi * g.ic.max(g.oc));
    let largest = all.iter().map(|r| r.rows * nt[2]).max().unwrap_or(0);
    let cap = block_tiles.max(largest).min(n_tiles);
    let npos = g.positions();
    let mut y = vec![0.0f32; g.oc * npos];
    let mut v = vec![0.0f32; n_xi * g.ic * cap];
    let mut m = vec![0.0f32; n_xi * g.oc * cap];
    let xv = x.as_f32();
    let r = residual.map(|r| r.as_f32());
    let mut first = 0;
    while first < all.len() {
        // Whole runs up to the block's capacity.
        let t0 = all[first].t;
        let mut last = first + 1;
        while last < all.len() && all[last].t + all[last].rows * nt[2] - t0 <= cap {
            last += 1;
        }
        let block = &all[first..last];
        let tb = block.iter().map(|r| r.rows * nt[2]).sum::<usize>();
        // Input transform, V[ξ][ic][tile].
        let v_ptr = SendPtr(v.as_mut_ptr());
        fast::par_ranges(g.ic * block.len(), |jobs| {
            let mut s = Scratch::default();
            for j in jobs {
                let (ic, run) = (j / block.len(), block[j % block.len()]);
                let lanes = run.rows * nt[2];
                let t = input_run(&g, &axes, nt, xv, ic, run, &mut s);
                for xi in 0..n_xi {
                    let at = (xi * g.ic + ic) * tb + run.t - t0;
                    // SAFETY: the values (ξ, ic, run) belong to this job alone and lie
                    // inside `v`.
                    unsafe {
                        std::ptr::copy_nonoverlapping(
                            t[xi * lanes..].as_ptr(),
                            v_ptr.get().add(at),
                            lanes,
                        );
                    }
                }
            }
        });
        // One GEMM per transformed position: with AVX-512, the positions split over the
        // threads, each product on one (ops/avx512.rs); else `matrixmultiply`, threaded
        // inside each product.
        if super::avx512::available() {
            let (v, m_ptr) = (&v, SendPtr(m.as_mut_ptr()));
            fast::par_ranges(n_xi, |xis| {
                for xi in xis {
                    // SAFETY: position ξ's rows of M belong to this job alone and lie
                    // inside `m` (n_xi x oc x cap values).
                    let mx = unsafe {
                        std::slice::from_raw_parts_mut(m_ptr.get().add(xi * g.oc * tb), g.oc * tb)
                    };
                    super::avx512::sgemm(
                        g.oc,
                        g.ic,
                        tb,
                        &u[xi * g.oc * g.ic..(xi + 1) * g.oc * g.ic],
                        &v[xi * g.ic * tb..(xi + 1) * g.ic * tb],
                        tb,
                        mx,
                        tb,
                    );
                }
            });
        } else {
            for xi in 0..n_xi {
                fast::sgemm(
                    g.oc,
                    g.ic,
                    tb,
                    &u[xi * g.oc * g.ic..(xi + 1) * g.oc * g.ic],
                    &v[xi * g.ic * tb..(xi + 1) * g.ic * tb],
                    &mut m[xi * g.oc * tb..],
                    tb,
                );
            }
        }
        // Output transform and epilogue.
        let (m, y_ptr) = (&m, SendPtr(y.as_mut_ptr()));
        fast::par_ranges(g.oc * block.len(), |jobs| {
            let mut s = Scratch::default();
            for j in jobs {
                let (oc, run) = (j / block.len(), block[j % block.len()]);
                let lanes = run.rows * nt[2];
                let bias = op.bias.as_ref().map_or(0.0, |b| b[oc]);
                let src = |xi: usize| &m[(xi * g.oc + oc) * tb + run.t - t0..][..lanes];
                output_run(&g, &axes, nt, src, run, &mut s, |p, val| {
                    let i = oc * npos + p;
                    let mut val = val + bias + r.map_or(0.0, |r| r[i]);
                    if op.relu {
                        val = val.max(0.0);
                    }
                    // SAFETY: the outputs of channel `oc` in this run's tiles belong to
                    // this job alone; `i` lies inside `y`.
                    unsafe { *y_ptr.get().add(i) = val };
                });
            }
        });
        first = last;
    }
    HostTensor::f32(&out_shape, y)
}

/// Per-thread buffers of the run transforms.
#[derive(Default)]
struct Scratch {
    row: Vec<f32>,
    d: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

/// Transformed input channel `ic` of the run's tiles: `[ξ][tile]`.
fn input_run<'a>(
    g: &Geom,
    axes: &[Axis; 3],
    nt: [usize; 3],
    x: &[f32],
    ic: usize,
    run: Run,
    s: &'a mut Scratch,
) -> &'a [f32] {
    let al = axes.map(|a| a.alpha());
    let (ntx, lanes) = (nt[2], run.rows * nt[2]);
    let (mz, my, mx) = (axes[0].m, axes[1].m, axes[2].m);
    let [id, ih, iw] = g.i;
    let plane = &x[ic * id * ih * iw..(ic + 1) * id * ih * iw];
    // One input row with its padding as zeros, long enough for every tile's window.
    let padded = mx * ntx + al[2];
    s.row.resize(padded, 0.0);
    s.d.resize(al[0] * al[1] * al[2] * lanes, 0.0);
    for za in 0..al[0] {
        let iz = (run.tz * mz + za) as isize - g.p[0] as isize;
        for ya in 0..al[1] {
            let base = (za * al[1] + ya) * al[2] * lanes;
            for r in 0..run.rows {
                let iy = ((run.ty + r) * my + ya) as isize - g.p[1] as isize;
                let inside = iz >= 0 && iy >= 0 && (iz as usize) < id && (iy as usize) < ih;
                s.row.fill(0.0);
                if inside {
                    let src = &plane[(iz as usize * ih + iy as usize) * iw..][..iw];
                    let n = iw.min(padded - g.p[2]);
                    s.row[g.p[2]..g.p[2] + n].copy_from_slice(&src[..n]);
                }
                for xa in 0..al[2] {
                    let d = &mut s.d[base + xa * lanes + r * ntx..][..ntx];
                    for (tx, v) in d.iter_mut().enumerate() {
                        *v = s.row[tx * mx + xa];
                    }
                }
            }
        }
    }
    apply3(&s.d, al, axes.map(|a| a.bt()), lanes, &mut s.a, &mut s.b)
}

/// Output-transforms one channel of the run's tiles from `src(ξ)` (that channel's
/// values at ξ) and hands each output inside the tensor to `put(position, value)`.
fn output_run<'a>(
    g: &Geom,
    axes: &[Axis; 3],
    nt: [usize; 3],
    src: impl Fn(usize) -> &'a [f32],
    run: Run,
    s: &mut Scratch,
    mut put: impl FnMut(usize, f32),
) {
    let al = axes.map(|a| a.alpha());
    let n_xi = al.iter().product::<usize>();
    let (ntx, lanes) = (nt[2], run.rows * nt[2]);
    let ms = axes.map(|a| a.m);
    let [od, oh, ow] = g.o;
    s.d.resize(n_xi * lanes, 0.0);
    for xi in 0..n_xi {
        s.d[xi * lanes..(xi + 1) * lanes].copy_from_slice(src(xi));
    }
    let out = apply3(&s.d, al, axes.map(|a| a.at()), lanes, &mut s.a, &mut s.b);
    let oz = run.tz * ms[0];
    for z in 0..ms[0].min(od - oz) {
        for r in 0..run.rows {
            let oy = (run.ty + r) * ms[1];
            for yy in 0..ms[1].min(oh - oy) {
                let base = ((oz + z) * oh + oy + yy) * ow;
                for xx in 0..ms[2] {
                    let o = &out[((z * ms[1] + yy) * ms[2] + xx) * lanes + r * ntx..][..ntx];
                    for (tx, v) in o.iter().enumerate() {
                        let ox = tx * ms[2] + xx;
                        if ox < ow {
                            put(base + ox, *v);
                        }
                    }
                }
            }
        }
    }
}
