// LayerNorm over the channels of [C, S]: one thread per position, two passes
// (mean, then biased variance), eps inside the square root.
#include "common.wgsl"

struct Params { c: u32, s: u32, eps: f32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = thread_id(th);
    if (p >= params.s) { return; }
    var sum = 0.0;
    for (var k = 0u; k < params.c; k++) { sum += x[k * params.s + p]; }
    let mean = sum / f32(params.c);
    var sq = 0.0;
    for (var k = 0u; k < params.c; k++) {
        let d = x[k * params.s + p] - mean;
        sq += d * d;
    }
    let inv = 1.0 / sqrt(sq / f32(params.c) + params.eps);
    for (var k = 0u; k < params.c; k++) {
        y[k * params.s + p] = (x[k * params.s + p] - mean) * inv * gamma[k] + beta[k];
    }
}
