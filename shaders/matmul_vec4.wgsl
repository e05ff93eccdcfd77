// C[M, N] = A[M, K] B[K, N] (+ bias[N]) (then ReLU) for K and N multiples of 4.
// Each thread computes a 4 x 4 block from vec4 loads of A rows and B rows (gemm.wgsl).
#include "common.wgsl"
#include "gemm.wgsl"

struct Params { m: u32, k: u32, n: u32, a_row0: u32, c_row0: u32, has_bias: u32, relu: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let n4 = params.n / 4u;
    let k4 = params.k / 4u;
    let blk = gemm_block(thread_id(th), params.m, n4);
    if (!blk.live) { return; }
    let m0 = blk.m0;
    let nb = blk.col;
    let rows = gemm_rows(params.a_row0, m0, params.m, k4);
    var acc = zero_block();
    for (var kq = 0u; kq < k4; kq++) {
        let bo = kq * 4u * n4 + nb;
        acc = gemm_step(acc, a[rows.x + kq], a[rows.y + kq], a[rows.z + kq], a[rows.w + kq],
                        b[bo], b[bo + n4], b[bo + 2u * n4], b[bo + 3u * n4]);
    }
    var bias4 = vec4<f32>(0.0);
    if (params.has_bias != 0u) {
        let n0 = nb * 4u;
        bias4 = vec4<f32>(bias[n0], bias[n0 + 1u], bias[n0 + 2u], bias[n0 + 3u]);
    }
    let out = gemm_epilogue(acc, bias4, params.relu != 0u);
    for (var r = 0u; r < 4u; r++) {
        let m = m0 + r;
        if (m >= params.m) { break; }
        c[(params.c_row0 + m) * n4 + nb] = out[r];
    }
}
