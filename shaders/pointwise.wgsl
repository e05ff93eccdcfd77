// 1x1 convolution (stride 1, no padding) as a GEMM: Y[OC, S] = W[OC, IC] X[IC, S],
// then + bias[oc] (+ residual) (ReLU). For IC and S multiples of 4: each thread computes
// 4 output channels x 4 positions from vec4 loads of W rows and X rows (gemm.wgsl).
#include "common.wgsl"
#include "gemm.wgsl"
#dtype XT 1
#dtype RT 4
#dtype YT 5

struct Params { oc: u32, ic: u32, s: u32, relu: u32, residual: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<XT>>;    // [IC, S]
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;   // [OC, IC]
@group(0) @binding(3) var<storage, read> bias: array<f32>;      // [OC]
@group(0) @binding(4) var<storage, read> res: array<vec4<RT>>;  // [OC, S] or a dummy
@group(0) @binding(5) var<storage, read_write> y: array<vec4<YT>>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let s4 = params.s / 4u;
    let k4 = params.ic / 4u;
    let blk = gemm_block(thread_id(th), params.oc, s4);
    if (!blk.live) { return; }
    let o0 = blk.m0;
    let nb = blk.col;
    let rows = gemm_rows(0u, o0, params.oc, k4);
    var block = zero_block();
    for (var kq = 0u; kq < k4; kq++) {
        let xo = kq * 4u * s4 + nb;
        block = gemm_step(block, w[rows.x + kq], w[rows.y + kq], w[rows.z + kq], w[rows.w + kq],
                          vec4<f32>(x[xo]), vec4<f32>(x[xo + s4]), vec4<f32>(x[xo + 2u * s4]),
                          vec4<f32>(x[xo + 3u * s4]));
    }
    var acc = array<vec4<f32>, 4>(block.r0, block.r1, block.r2, block.r3);
    for (var r = 0u; r < 4u; r++) {
        let o = o0 + r;
        if (o >= params.oc) { break; }
        var v = acc[r] + bias[o];
        let idx = o * s4 + nb;
        if (params.residual != 0u) { v += vec4<f32>(res[idx]); }
        if (params.relu != 0u) { v = max(v, vec4<f32>(0.0)); }
        y[idx] = vec4<YT>(v);
    }
}
