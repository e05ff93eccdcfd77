// out[k, r] = x[r, idx[k]] for x viewed as [R, S]; an index >= S gives 0.
#include "common.wgsl"
#dtype XT 1

struct Params { r: u32, s: u32, k: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.k * params.r) { return; }
    let k = i / params.r;
    let r = i % params.r;
    let j = idx[k];
    var v = 0.0;
    if (j < params.s) { v = f32(x[r * params.s + j]); }
    y[i] = v;
}
