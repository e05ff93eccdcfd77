// Per-channel affine (folded BatchNorm): y[c, i] = x[c, i] * scale[c] + shift[c],
// then ReLU when params.relu != 0.
#include "common.wgsl"

struct Params { n: u32, inner: u32, relu: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> scale: array<f32>;
@group(0) @binding(3) var<storage, read> shift: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.n) { return; }
    let c = i / params.inner;
    var v = x[i] * scale[c] + shift[c];
    if (params.relu != 0u) { v = max(v, 0.0); }
    y[i] = v;
}
