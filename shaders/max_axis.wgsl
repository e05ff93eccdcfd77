// Max over the middle axis of a tensor viewed as [outer, n, inner] -> [outer, inner]
// (the TPV plane pools).
#include "common.wgsl"
#dtype XT 1
#dtype YT 2

struct Params { outer: u32, n: u32, inner: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var<storage, read_write> y: array<YT>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.outer * params.inner) { return; }
    let o = i / params.inner;
    let j = i % params.inner;
    let base = o * params.n * params.inner + j;
    var m = f32(x[base]);
    for (var k = 1u; k < params.n; k++) {
        m = max(m, f32(x[base + k * params.inner]));
    }
    y[i] = YT(m);
}
