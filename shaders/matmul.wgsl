// C[M, N] = A[M, K] B[K, N] (+ bias[N]) (then ReLU), any sizes.
// Each thread computes a 4 x 4 block; loads use clamped indices so the k loop has no
// branches, and only in-range results are stored. The block and its epilogue are
// gemm.wgsl's.
#include "common.wgsl"
#include "gemm.wgsl"

struct Params { m: u32, k: u32, n: u32, a_row0: u32, c_row0: u32, has_bias: u32, relu: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let blk = gemm_block(thread_id(th), params.m, (params.n + 3u) / 4u);
    if (!blk.live) { return; }
    let m0 = blk.m0;
    let n0 = blk.col * 4u;
    let K = params.k;
    let rows = gemm_rows(params.a_row0, m0, params.m, K);
    let cols = vec4<u32>(min(n0, params.n - 1u), min(n0 + 1u, params.n - 1u),
                         min(n0 + 2u, params.n - 1u), min(n0 + 3u, params.n - 1u));
    var acc = zero_block();
    for (var kk = 0u; kk < K; kk++) {
        let bo = kk * params.n;
        let bv = vec4<f32>(b[bo + cols.x], b[bo + cols.y], b[bo + cols.z], b[bo + cols.w]);
        acc.r0 += a[rows.x + kk] * bv;
        acc.r1 += a[rows.y + kk] * bv;
        acc.r2 += a[rows.z + kk] * bv;
        acc.r3 += a[rows.w + kk] * bv;
    }
    var bias4 = vec4<f32>(0.0);
    if (params.has_bias != 0u) {
        bias4 = vec4<f32>(bias[cols.x], bias[cols.y], bias[cols.z], bias[cols.w]);
    }
    let out = gemm_epilogue(acc, bias4, params.relu != 0u);
    for (var r = 0u; r < 4u; r++) {
        let m = m0 + r;
        if (m >= params.m) { break; }
        let o = (params.c_row0 + m) * params.n;
        for (var j = 0u; j < 4u; j++) {
            if (n0 + j < params.n) { c[o + n0 + j] = out[r][j]; }
        }
    }
}
