// Softmax over the channels of [C, S], one thread per position, max-subtracted.
#include "common.wgsl"
#dtype XT 1
#dtype YT 2

struct Params { c: u32, s: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var<storage, read_write> y: array<YT>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = thread_id(th);
    if (p >= params.s) { return; }
    var m = f32(x[p]);
    for (var k = 1u; k < params.c; k++) { m = max(m, f32(x[k * params.s + p])); }
    var sum = 0.0;
    for (var k = 0u; k < params.c; k++) { sum += exp(f32(x[k * params.s + p]) - m); }
    for (var k = 0u; k < params.c; k++) {
        y[k * params.s + p] = YT(exp(f32(x[k * params.s + p]) - m) / sum);
    }
}
