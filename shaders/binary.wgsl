// y = a (op) b elementwise; OP: 0 add, 1 mul.
#include "common.wgsl"

struct Params { n: u32 }

override OP: u32 = 0u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.n) { return; }
    if (OP == 0u) {
        y[i] = a[i] + b[i];
    } else {
        y[i] = a[i] * b[i];
    }
}
