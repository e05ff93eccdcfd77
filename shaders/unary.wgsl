// y = f(x) elementwise; OP selects f: 0 relu, 1 sigmoid, 2 tanh, 3 exp.
#include "common.wgsl"

struct Params { n: u32 }

override OP: u32 = 0u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// tanh written with exp(-2|v|) so that large |v| gives +-1, never inf/inf.
fn stable_tanh(v: f32) -> f32 {
    let e = exp(-2.0 * abs(v));
    return sign(v) * (1.0 - e) / (1.0 + e);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.n) { return; }
    let v = x[i];
    var r: f32;
    switch OP {
        case 0u: { r = max(v, 0.0); }
        case 1u: { r = 1.0 / (1.0 + exp(-v)); }
        case 2u: { r = stable_tanh(v); }
        default: { r = exp(v); }
    }
    y[i] = r;
}
