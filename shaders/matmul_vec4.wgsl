// C[M, N] = A[M, K] B[K, N] (+ bias[N]) (then ReLU) for K and N multiples of 4.
// Each thread computes a 4 x 4 block from vec4 loads of A rows and B rows.
#include "common.wgsl"

struct Params { m: u32, k: u32, n: u32, a_row0: u32, c_row0: u32, has_bias: u32, relu: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid);
    let n4 = params.n / 4u;
    let k4 = params.k / 4u;
    let mb = (params.m + 3u) / 4u;
    if (t >= n4 * mb) { return; }
    let m0 = (t / n4) * 4u;
    let nb = t % n4;
    let r0 = (params.a_row0 + min(m0, params.m - 1u)) * k4;
    let r1 = (params.a_row0 + min(m0 + 1u, params.m - 1u)) * k4;
    let r2 = (params.a_row0 + min(m0 + 2u, params.m - 1u)) * k4;
    let r3 = (params.a_row0 + min(m0 + 3u, params.m - 1u)) * k4;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kq = 0u; kq < k4; kq++) {
        let bo = kq * 4u * n4 + nb;
        let b0 = b[bo];
        let b1 = b[bo + n4];
        let b2 = b[bo + 2u * n4];
        let b3 = b[bo + 3u * n4];
        let a0 = a[r0 + kq];
        let a1 = a[r1 + kq];
        let a2 = a[r2 + kq];
        let a3 = a[r3 + kq];
        acc0 += a0.x * b0 + a0.y * b1 + a0.z * b2 + a0.w * b3;
        acc1 += a1.x * b0 + a1.y * b1 + a1.z * b2 + a1.w * b3;
        acc2 += a2.x * b0 + a2.y * b1 + a2.z * b2 + a2.w * b3;
        acc3 += a3.x * b0 + a3.y * b1 + a3.z * b2 + a3.w * b3;
    }
    var bias4 = vec4<f32>(0.0);
    if (params.has_bias != 0u) {
        let n0 = nb * 4u;
        bias4 = vec4<f32>(bias[n0], bias[n0 + 1u], bias[n0 + 2u], bias[n0 + 3u]);
    }
    var acc = array<vec4<f32>, 4>(acc0 + bias4, acc1 + bias4, acc2 + bias4, acc3 + bias4);
    for (var r = 0u; r < 4u; r++) {
        let m = m0 + r;
        if (m >= params.m) { break; }
        var v = acc[r];
        if (params.relu != 0u) { v = max(v, vec4<f32>(0.0)); }
        c[(params.c_row0 + m) * n4 + nb] = v;
    }
}
