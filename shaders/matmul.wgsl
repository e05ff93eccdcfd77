// C[M, N] = A[M, K] B[K, N] (+ bias[N]) (then ReLU), any sizes.
// Each thread computes a 4 x 4 block; loads use clamped indices so the k loop has no
// branches, and only in-range results are stored.
#include "common.wgsl"

struct Params { m: u32, k: u32, n: u32, a_row0: u32, c_row0: u32, has_bias: u32, relu: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid);
    let nb = (params.n + 3u) / 4u;
    let mb = (params.m + 3u) / 4u;
    if (t >= nb * mb) { return; }
    let m0 = (t / nb) * 4u;
    let n0 = (t % nb) * 4u;
    let K = params.k;
    var rows: array<u32, 4>;
    for (var r = 0u; r < 4u; r++) {
        rows[r] = (params.a_row0 + min(m0 + r, params.m - 1u)) * K;
    }
    let cols = vec4<u32>(min(n0, params.n - 1u), min(n0 + 1u, params.n - 1u),
                         min(n0 + 2u, params.n - 1u), min(n0 + 3u, params.n - 1u));
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kk = 0u; kk < K; kk++) {
        let bo = kk * params.n;
        let bv = vec4<f32>(b[bo + cols.x], b[bo + cols.y], b[bo + cols.z], b[bo + cols.w]);
        acc0 += a[rows[0] + kk] * bv;
        acc1 += a[rows[1] + kk] * bv;
        acc2 += a[rows[2] + kk] * bv;
        acc3 += a[rows[3] + kk] * bv;
    }
    var bias4 = vec4<f32>(0.0);
    if (params.has_bias != 0u) {
        bias4 = vec4<f32>(bias[cols.x], bias[cols.y], bias[cols.z], bias[cols.w]);
    }
    var acc = array<vec4<f32>, 4>(acc0 + bias4, acc1 + bias4, acc2 + bias4, acc3 + bias4);
    for (var r = 0u; r < 4u; r++) {
        let m = m0 + r;
        if (m >= params.m) { break; }
        var v = acc[r];
        if (params.relu != 0u) { v = max(v, vec4<f32>(0.0)); }
        let o = (params.c_row0 + m) * params.n;
        for (var j = 0u; j < 4u; j++) {
            if (n0 + j < params.n) { c[o + n0 + j] = v[j]; }
        }
    }
}
