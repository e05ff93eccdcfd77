//! The cpu backend's fast path: convolutions (Winograd where it applies, see
//! `winograd`, else im2col in chunks) and matrix products through a SIMD GEMM (the
//! AVX-512 kernel of `avx512` where the CPU has it, else `matrixmultiply`, threaded). The plain references in each op
//! module stay the test oracle; tests/fast_cpu.rs checks this path against them.

use std::ops::Range;

use super::conv::Conv;
use crate::tensor::HostTensor;

/// Environment variable capping the cpu backend's threads (default: every core).
pub const THREADS_ENV: &str = "SPHERE_CPU_THREADS";

/// Threads the cpu backend's own loops use: `SPHERE_CPU_THREADS`, else every core.
/// (The GEMM crate reads `MATMUL_NUM_THREADS`; the binary sets it from the same value.)
pub fn threads() -> usize {
    std::env::var(THREADS_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Runs `f` on one contiguous part of `0..n` per thread of the cpu backend and returns
/// each part's range and result, in order. The parts' results are what a single call
/// `f(0..n)` would give piecewise when `f` treats every index on its own.
pub fn par_ranges<T: Send>(
    n: usize,
    f: impl Fn(Range<usize>) -> T + Sync,
) -> Vec<(Range<usize>, T)> {
    let per = n.div_ceil(threads().min(n).max(1)).max(1);
    let f = &f;
    std::thread::scope(|scope| {
        let parts: Vec<_> = (0..n)
            .step_by(per)
            .map(|a| {
                let r = a..(a + per).min(n);
                (r.clone(), scope.spawn(move || f(r)))
            })
            .collect();
        parts
            .into_iter()
            .map(|(r, h)| (r, h.join().expect("a cpu backend worker panicked")))
            .collect()
    })
}

/// Fills `out`, rows of `row_len` values, with one contiguous run of rows per thread of
/// the cpu backend: `f(rows, chunk)` writes rows `rows` into `chunk` (their values).
/// The parts are written in place: no copy, no second buffer.
pub fn par_rows(out: &mut [f32], row_len: usize, f: impl Fn(Range<usize>, &mut [f32]) + Sync) {
    let n = out.len().checked_div(row_len).unwrap_or(0);
    if n == 0 {
        return;
    }
    assert!(
        out.len().is_multiple_of(row_len),
        "{} values are no whole rows of {row_len}",
        out.len()
    );
    let per = n.div_ceil(threads().min(n)).max(1);
    let f = &f;
    std::thread::scope(|scope| {
        for (i, chunk) in out.chunks_mut(per * row_len).enumerate() {
            let rows = i * per..(i * per + chunk.len() / row_len);
            scope.spawn(move || f(rows, chunk));
        }
    });
}

/// One worker's columns `cols` of a row-major matrix of `n` columns (see
/// [`par_columns`]): its part of every row, disjoint from the other workers'.
pub struct Columns<'a> {
    ptr: SendPtr,
    len: usize,
    n: usize,
    cols: Range<usize>,
    _buffer: std::marker::PhantomData<&'a mut [f32]>,
}

impl Columns<'_> {
    /// This worker's columns.
    pub fn cols(&self) -> Range<usize> {
        self.cols.clone()
    }

    /// This worker's part of row `r`.
    pub fn row(&mut self, r: usize) -> &mut [f32] {
        let start = r
            .checked_mul(self.n)
            .and_then(|s| s.checked_add(self.cols.start))
            .filter(|s| {
                s.checked_add(self.cols.len())
                    .is_some_and(|e| e <= self.len)
            });
        let Some(start) = start else {
            panic!("row {r} out of range");
        };
        // SAFETY: in bounds (checked above); the workers' column ranges are disjoint
        // (`cols` is private, set only by `split_columns`) and each `Columns` is used by
        // one worker, so no element is aliased; `&mut self` keeps this worker's row
        // slices from overlapping each other.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.get().add(start), self.cols.len()) }
    }
}

/// Splits the `n` columns of the row-major matrices `outs` (each `[rows, n]`, its rows
/// from its length) into one contiguous range per thread of the cpu backend, in whole
/// units of `unit` columns, and runs `f(cols, parts)` on each: `parts` are the
/// thread's columns of each matrix, written in place.
pub fn par_columns<const K: usize>(
    outs: [&mut [f32]; K],
    n: usize,
    unit: usize,
    f: impl Fn(Range<usize>, [Columns<'_>; K]) + Sync,
) {
    split_columns(outs, n, unit, threads(), f)
}

/// [`par_columns`] on `workers` scoped threads (1: all columns on one).
pub fn split_columns<const K: usize>(
    outs: [&mut [f32]; K],
    n: usize,
    unit: usize,
    workers: usize,
    f: impl Fn(Range<usize>, [Columns<'_>; K]) + Sync,
) {
    if n == 0 {
        return;
    }
    assert!(
        unit > 0 && n.is_multiple_of(unit),
        "{n} columns in units of {unit}"
    );
    for o in &outs {
        assert!(
            o.len().is_multiple_of(n),
            "a matrix of {} values has no {n} columns",
            o.len()
        );
    }
    let units = n / unit;
    let per = units.div_ceil(workers.min(units).max(1)) * unit;
    let bufs = outs.map(|o| (SendPtr(o.as_mut_ptr()), o.len()));
    let f = &f;
    std::thread::scope(|scope| {
        for a in (0..n).step_by(per) {
            let cols = a..(a + per).min(n);
            let parts = bufs.each_ref().map(|&(ptr, len)| Columns {
                ptr,
                len,
                n,
                cols: cols.clone(),
                _buffer: std::marker::PhantomData,
            });
            scope.spawn(move || f(cols, parts));
        }
    });
}

/// Largest im2col chunk, in f32 values (16 MiB).
const CHUNK_VALUES: usize = 4 << 20;

/// `C[m, n] (row stride ldc) = A[m, k] B[k, n]` (row-major, contiguous A and B).
///
/// With AVX-512 the product splits over the threads by panels of 32 columns (or, for
/// narrow products, by rows), each part on the kernel of ops/avx512.rs; else
/// `matrixmultiply`, threaded inside.
pub(crate) fn sgemm(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32], ldc: usize) {
    if !super::avx512::available() || m == 0 || n == 0 || k == 0 {
        return sgemm_strided(m, k, n, a, b, (n, 1), c, ldc);
    }
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= (m - 1) * ldc + n);
    let (a_ptr, b_ptr) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let c_ptr = SendPtr(c.as_mut_ptr());
    let panels = n.div_ceil(32);
    if panels >= threads() {
        par_ranges(panels, |ps| {
            let cols = ps.start * 32..(ps.end * 32).min(n);
            // SAFETY: A, B and C hold the extents (asserted); this part writes only
            // columns `cols` of C's m rows, which no other part touches.
            unsafe {
                super::avx512::sgemm_raw(
                    m,
                    k,
                    cols.len(),
                    a_ptr as *const f32,
                    (b_ptr as *const f32).add(cols.start),
                    n,
                    c_ptr.get().add(cols.start),
                    ldc,
                )
            }
        });
    } else {
        par_ranges(m.div_ceil(8), |rs| {
            let rows = rs.start * 8..(rs.end * 8).min(m);
            // SAFETY: as above; this part writes only rows `rows` of C.
            unsafe {
                super::avx512::sgemm_raw(
                    rows.len(),
                    k,
                    n,
                    (a_ptr as *const f32).add(rows.start * k),
                    b_ptr as *const f32,
                    n,
                    c_ptr.get().add(rows.start * ldc),
                    ldc,
                )
            }
        });
    }
}

/// A raw pointer the scoped threads write disjoint parts of a buffer through (here and
/// in the Winograd transforms).
#[derive(Clone, Copy)]
pub(super) struct SendPtr(pub(super) *mut f32);
// SAFETY: used only for writes to disjoint elements, joined before the buffer is read.
unsafe impl Send for SendPtr {}
// SAFETY: as above; the workers share the pointer, never an element.
unsafe impl Sync for SendPtr {}
impl SendPtr {
    pub(super) fn get(self) -> *mut f32 {
        self.0
    }
}

/// Like [`sgemm`] with B's (row, column) strides given, e.g. `(1, k)` to read a
/// row-major `[n, k]` matrix as its transpose.
#[allow(clippy::too_many_arguments)]
fn sgemm_strided(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    (rsb, csb): (usize, usize),
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    let b_extent = if k == 0 {
        0
    } else {
        (k - 1) * rsb + (n - 1) * csb + 1
    };
    assert!(a.len() >= m * k && b.len() >= b_extent && c.len() >= (m - 1) * ldc + n);
    // SAFETY: the slices hold at least the elements the strides address (asserted).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            0.0,
            c.as_mut_ptr(),
            ldc as isize,
            1,
        );
    }
}

/// `A B (+ bias) (ReLU)` for `A [M, K]`, `B [K, N]`.
pub fn matmul(a: &HostTensor, b: &HostTensor, bias: Option<&[f32]>, relu: bool) -> HostTensor {
    let (m, k, n) = (a.shape[0], a.shape[1], b.shape[1]);
    let mut c = vec![0.0f32; m * n];
    sgemm(m, k, n, a.as_f32(), b.as_f32(), &mut c, n);
    epilogue(m, n, c, bias, relu)
}

/// `x W^T (+ bias) (ReLU)` for `x [M, I]` and W in PyTorch layout `[O, I]`, read in
/// place through strides (no transposed copy per run).
pub fn linear(x: &HostTensor, w: &HostTensor, bias: Option<&[f32]>, relu: bool) -> HostTensor {
    let (m, k, n) = (x.shape[0], x.shape[1], w.shape[0]);
    let mut c = vec![0.0f32; m * n];
    sgemm_strided(m, k, n, x.as_f32(), w.as_f32(), (1, k), &mut c, n);
    epilogue(m, n, c, bias, relu)
}

fn epilogue(m: usize, n: usize, mut c: Vec<f32>, bias: Option<&[f32]>, relu: bool) -> HostTensor {
    for row in c.chunks_exact_mut(n.max(1)) {
        if let Some(bias) = bias {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
        if relu {
            row.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
    HostTensor::f32(&[m, n], c)
}

/// Row `row` (= input channel and tap `((ic * kd + a) * kh + b) * kw + c`) of the
/// im2col matrix for output positions `p0..p0 + dst.len()`, zero where the tap falls in
/// the padding. Walks the positions in runs along the last axis.
fn im2col_row(g: &super::conv::Geom, xv: &[f32], row: usize, p0: usize, dst: &mut [f32]) {
    let [id, ih, iw] = g.i;
    let [_, oh, ow] = g.o;
    let [kd, kh, kw] = g.k;
    let (c, rest) = (row % kw, row / kw);
    let (b, rest) = (rest % kh, rest / kh);
    let (a, ic) = (rest % kd, rest / kd);
    let mut j = 0;
    while j < dst.len() {
        let p = p0 + j;
        let (z, yy, x0) = (p / (oh * ow), (p / ow) % oh, p % ow);
        let run = (ow - x0).min(dst.len() - j);
        let seg = &mut dst[j..j + run];
        let iz = (z * g.s[0] + a) as isize - g.p[0] as isize;
        let iy = (yy * g.s[1] + b) as isize - g.p[1] as isize;
        if iz < 0 || iy < 0 || iz as usize >= id || iy as usize >= ih {
            seg.fill(0.0);
        } else {
            let base = ((ic * id + iz as usize) * ih + iy as usize) * iw;
            let src = &xv[base..base + iw];
            for (t, v) in seg.iter_mut().enumerate() {
                let ix = ((x0 + t) * g.s[2] + c) as isize - g.p[2] as isize;
                *v = if ix >= 0 && (ix as usize) < iw {
                    src[ix as usize]
                } else {
                    0.0
                };
            }
        }
        j += run;
    }
}

/// Convolution through im2col + GEMM, same epilogue as the reference.
pub fn conv(op: &Conv, x: &HostTensor, residual: Option<&HostTensor>) -> HostTensor {
    let g = op.geom(&x.shape).expect("shape checked by the graph");
    if let Some(axes) = super::winograd::axes(&g).filter(|_| op.winograd) {
        let w = op.weight.as_f32();
        let u = op
            .winograd_weights
            .get_or_init(|| super::winograd::transform_weights(w, g.oc, g.ic, g.k, &axes));
        return super::winograd::conv(op, axes, u, x, residual);
    }
    let out_shape = op.out_shape(&x.shape).expect("checked");
    let taps = g.k.iter().product::<usize>();
    let kdim = g.ic * taps;
    let npos = g.o.iter().product::<usize>();
    let xv = x.as_f32();
    let w = op.weight.as_f32(); // [OC, IC * taps], row-major already
    let mut y = vec![0.0f32; g.oc * npos];
    let pointwise = taps == 1 && g.s == [1, 1, 1] && g.p == [0, 0, 0];
    if pointwise {
        sgemm(g.oc, kdim, npos, w, xv, &mut y, npos);
    } else {
        let chunk = (CHUNK_VALUES / kdim.max(1)).clamp(64, npos.max(64));
        let mut col = vec![0.0f32; kdim * chunk.min(npos)];
        let threads = threads();
        let mut p0 = 0;
        while p0 < npos {
            let n = chunk.min(npos - p0);
            // Rows of the column matrix (one per input channel and tap), split over
            // the threads.
            let per = kdim.div_ceil(threads);
            std::thread::scope(|scope| {
                for (t, rows) in col[..kdim * n].chunks_mut(per * n).enumerate() {
                    scope.spawn(move || {
                        for (i, dst) in rows.chunks_mut(n).enumerate() {
                            im2col_row(&g, xv, t * per + i, p0, dst);
                        }
                    });
                }
            });
            sgemm(g.oc, kdim, n, w, &col[..kdim * n], &mut y[p0..], npos);
            p0 += n;
        }
    }
    let r = residual.map(|r| r.as_f32());
    for oc in 0..g.oc {
        let b = op.bias.as_ref().map_or(0.0, |b| b[oc]);
        for (i, v) in y[oc * npos..(oc + 1) * npos].iter_mut().enumerate() {
            *v += b + r.map_or(0.0, |r| r[oc * npos + i]);
            if op.relu {
                *v = v.max(0.0);
            }
        }
    }
    HostTensor::f32(&out_shape, y)
}
