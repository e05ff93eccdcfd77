// Index of the largest channel of [C, S] per position; ties keep the lower index.
#include "common.wgsl"

struct Params { c: u32, s: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<u32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = thread_id(th);
    if (p >= params.s) { return; }
    var best = 0u;
    var m = x[p];
    for (var k = 1u; k < params.c; k++) {
        let v = x[k * params.s + p];
        if (v > m) { m = v; best = k; }
    }
    y[p] = best;
}
