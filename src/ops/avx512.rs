//! An AVX-512 single-precision GEMM for the cpu backend: the Winograd products (one
//! `M_ξ = U_ξ V_ξ` per transformed position, ops/winograd.rs) and `fast::sgemm` (1x1
//! and im2col convolutions, matmuls).
//!
//! Why not `matrixmultiply` there: a Winograd block is 144 small GEMMs (128 x 128 times
//! 128 x ~220 at `full`), and each call packs both operands and splits itself over the
//! threads. Here each call is single-threaded and reads its operands in place (the
//! transformed values' rows are already contiguous along the tiles), and the callers
//! split the work over the threads instead (by ξ, by column panels or by rows). The kernel keeps an 8 x 32 block of
//! C in 16 zmm registers: per step of K, two loads of B's row, 8 broadcasts of A's
//! column and 16 FMAs. Masked loads and stores cover the last columns.
//!
//! Used only where the CPU has AVX-512F (checked at run time); elsewhere the callers use
//! `matrixmultiply`.

use std::sync::OnceLock;

/// Environment variable that keeps the kernel off (for A/B runs).
pub const DISABLE_ENV: &str = "SPHERE_NO_AVX512";

/// Whether this CPU runs the kernel (AVX-512F, and `SPHERE_NO_AVX512` unset), checked
/// once.
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        if std::env::var(DISABLE_ENV).is_ok_and(|v| !v.trim().is_empty() && v.trim() != "0") {
            return false;
        }
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx512f")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// `C[m, n] (row stride ldc) = A[m, k] B[k, n] (row stride ldb)`, A row-major and
/// contiguous, on the calling thread. Panics where [`available`] is false.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() >= m * k, "A has {} values for {m} x {k}", a.len());
    assert!(k == 0 || b.len() >= (k - 1) * ldb + n, "B too short");
    assert!(c.len() >= (m - 1) * ldc + n, "C too short");
    assert!(ldb >= n && ldc >= n, "row strides shorter than the rows");
    // SAFETY: the slices hold every element addressed (asserted above: m rows of A of k
    // values, k rows of B and m rows of C of n values at their strides), and `c` is
    // borrowed mutably, so nothing else touches those elements.
    unsafe { sgemm_raw(m, k, n, a.as_ptr(), b.as_ptr(), ldb, c.as_mut_ptr(), ldc) }
}

/// [`sgemm`] on raw pointers, for callers whose threads write disjoint parts of one C
/// (a slice per part would overlap the others' rows or columns).
///
/// # Safety
/// `a` must hold `m * k` readable values; `b` the values `kk * ldb + j` and `c` the
/// values `i * ldc + j` for `kk < k`, `i < m`, `j < n`, with `ldb, ldc >= n`; nothing
/// else may read or write those elements of `c` during the call. Panics where
/// [`available`] is false.
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm_raw(
    m: usize,
    k: usize,
    n: usize,
    a: *const f32,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
) {
    assert!(available(), "avx512::sgemm needs AVX-512F");
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX-512F is present (asserted); the caller guarantees the extents.
    unsafe {
        kernel::sgemm(m, k, n, a, b, ldb, c, ldc)
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (k, a, b, ldb, c, ldc);
}

#[cfg(target_arch = "x86_64")]
mod kernel {
    use std::arch::x86_64::*;

    /// Rows and columns of C a block keeps in registers.
    const MR: usize = 8;
    const NR: usize = 32;

    /// The lanes `0..n` of a 16-lane mask.
    fn mask(n: usize) -> __mmask16 {
        if n >= 16 {
            0xffff
        } else {
            ((1u32 << n) - 1) as __mmask16
        }
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn sgemm(
        m: usize,
        k: usize,
        n: usize,
        a: *const f32,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
    ) {
        // Column panels outermost: a panel of B (k x 32) stays in L1 over all of A.
        for j0 in (0..n).step_by(NR) {
            let cols = (n - j0).min(NR);
            let (m0, m1) = (mask(cols), mask(cols.saturating_sub(16)));
            let mut i0 = 0;
            while i0 < m {
                let (a, b, c) = (a.add(i0 * k), b.add(j0), c.add(i0 * ldc + j0));
                match m - i0 {
                    r if r >= MR => block::<MR>(k, a, b, ldb, c, ldc, m0, m1),
                    7 => block::<7>(k, a, b, ldb, c, ldc, m0, m1),
                    6 => block::<6>(k, a, b, ldb, c, ldc, m0, m1),
                    5 => block::<5>(k, a, b, ldb, c, ldc, m0, m1),
                    4 => block::<4>(k, a, b, ldb, c, ldc, m0, m1),
                    3 => block::<3>(k, a, b, ldb, c, ldc, m0, m1),
                    2 => block::<2>(k, a, b, ldb, c, ldc, m0, m1),
                    _ => block::<1>(k, a, b, ldb, c, ldc, m0, m1),
                }
                i0 += MR;
            }
        }
    }

    /// R rows x 32 columns of C (lanes outside `m0`, `m1` untouched).
    #[inline]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const R: usize>(
        k: usize,
        a: *const f32,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        m0: __mmask16,
        m1: __mmask16,
    ) {
        let mut lo = [_mm512_setzero_ps(); R];
        let mut hi = [_mm512_setzero_ps(); R];
        for kk in 0..k {
            let row = b.add(kk * ldb);
            let b0 = _mm512_maskz_loadu_ps(m0, row);
            // The second half's address may lie past B when its mask is empty (masked
            // lanes are never read): wrapping, not `add`.
            let b1 = _mm512_maskz_loadu_ps(m1, row.wrapping_add(16));
            for r in 0..R {
                let av = _mm512_set1_ps(*a.add(r * k + kk));
                lo[r] = _mm512_fmadd_ps(av, b0, lo[r]);
                hi[r] = _mm512_fmadd_ps(av, b1, hi[r]);
            }
        }
        for r in 0..R {
            _mm512_mask_storeu_ps(c.add(r * ldc), m0, lo[r]);
            _mm512_mask_storeu_ps(c.wrapping_add(r * ldc + 16), m1, hi[r]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a naive triple loop on odd and round sizes (every row-block remainder,
    /// column tails inside either half of a panel, strided B and C). Skipped, saying so,
    /// where the CPU has no AVX-512F.
    #[test]
    fn matches_the_naive_product() {
        if !available() {
            println!("no AVX-512F on this CPU: the kernel is not used here");
            return;
        }
        let mut seed = 1u32;
        let mut rand = move || {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            (seed >> 8) as f32 / (1 << 24) as f32 - 0.5
        };
        for (m, k, n, pad) in [
            (1, 1, 1, 0),
            (8, 16, 32, 0),
            (13, 7, 45, 3),
            (128, 128, 227, 0),
            (23, 40, 17, 5),
            (7, 0, 9, 0),
        ] {
            let (ldb, ldc) = (n + pad, n + 2 * pad);
            let a: Vec<f32> = (0..m * k).map(|_| rand()).collect();
            let b: Vec<f32> = (0..k * ldb).map(|_| rand()).collect();
            let mut c = vec![7.0f32; m * ldc];
            sgemm(m, k, n, &a, &b, ldb, &mut c, ldc);
            for i in 0..m {
                for j in 0..ldc {
                    let got = c[i * ldc + j];
                    if j >= n {
                        assert_eq!(got, 7.0, "({m}, {k}, {n}): padding ({i}, {j}) written");
                        continue;
                    }
                    let want: f64 = (0..k)
                        .map(|kk| a[i * k + kk] as f64 * b[kk * ldb + j] as f64)
                        .sum();
                    let tol = 1e-5 * (k as f64).sqrt().max(1.0);
                    assert!(
                        (got as f64 - want).abs() <= tol,
                        "({m}, {k}, {n}) at ({i}, {j}): {got} vs {want}"
                    );
                }
            }
        }
    }
}
