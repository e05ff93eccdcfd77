// Gaussian properties from MLP_GS rows [o(3), s(3), r(4), a(1)] (SPEC §4.4), one thread
// per anchor: mean = centre + tanh(o), scale = s_max sigmoid(s), unit quaternion,
// opacity = sigmoid(a).
#include "common.wgsl"

struct Params { k: u32, gy: u32, gz: u32, scale_max: f32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> raw: array<f32>;     // [K, 11]
@group(0) @binding(2) var<storage, read> anchors: array<u32>; // [K]
@group(0) @binding(3) var<storage, read_write> g: array<f32>; // [K, 11]

fn stable_tanh(v: f32) -> f32 {
    let e = exp(-2.0 * abs(v));
    return sign(v) * (1.0 - e) / (1.0 + e);
}

fn sigmoid(v: f32) -> f32 {
    return 1.0 / (1.0 + exp(-v));
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let k = thread_id(th);
    if (k >= params.k) { return; }
    let a = anchors[k];
    let centre = vec3<f32>(f32(a / (params.gy * params.gz)), f32((a / params.gz) % params.gy),
                           f32(a % params.gz)) + 0.5;
    let b = k * 11u;
    for (var d = 0u; d < 3u; d++) {
        g[b + d] = centre[d] + stable_tanh(raw[b + d]);
        g[b + 3u + d] = params.scale_max * sigmoid(raw[b + 3u + d]);
    }
    let q = vec4<f32>(raw[b + 6u], raw[b + 7u], raw[b + 8u], raw[b + 9u]);
    let norm = max(sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w), 1e-12);
    for (var d = 0u; d < 4u; d++) {
        g[b + 6u + d] = q[d] / norm;
    }
    g[b + 10u] = sigmoid(raw[b + 10u]);
}
