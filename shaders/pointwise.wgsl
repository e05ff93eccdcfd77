// 1x1 convolution (stride 1, no padding) as a GEMM: Y[OC, S] = W[OC, IC] X[IC, S],
// then + bias[oc] (+ residual) (ReLU). For IC and S multiples of 4: each thread computes
// 4 output channels x 4 positions from vec4 loads of W rows and X rows.
#include "common.wgsl"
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
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid);
    let s4 = params.s / 4u;
    let k4 = params.ic / 4u;
    let mb = (params.oc + 3u) / 4u;
    if (t >= s4 * mb) { return; }
    let o0 = (t / s4) * 4u;
    let nb = t % s4;
    let r0 = min(o0, params.oc - 1u) * k4;
    let r1 = min(o0 + 1u, params.oc - 1u) * k4;
    let r2 = min(o0 + 2u, params.oc - 1u) * k4;
    let r3 = min(o0 + 3u, params.oc - 1u) * k4;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kq = 0u; kq < k4; kq++) {
        let xo = kq * 4u * s4 + nb;
        let x0 = vec4<f32>(x[xo]);
        let x1 = vec4<f32>(x[xo + s4]);
        let x2 = vec4<f32>(x[xo + 2u * s4]);
        let x3 = vec4<f32>(x[xo + 3u * s4]);
        let a0 = w[r0 + kq];
        let a1 = w[r1 + kq];
        let a2 = w[r2 + kq];
        let a3 = w[r3 + kq];
        acc0 += a0.x * x0 + a0.y * x1 + a0.z * x2 + a0.w * x3;
        acc1 += a1.x * x0 + a1.y * x1 + a1.z * x2 + a1.w * x3;
        acc2 += a2.x * x0 + a2.y * x1 + a2.z * x2 + a2.w * x3;
        acc3 += a3.x * x0 + a3.y * x1 + a3.z * x2 + a3.w * x3;
    }
    var acc = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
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
