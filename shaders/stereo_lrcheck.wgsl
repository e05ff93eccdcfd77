// Left-right consistency: keeps the left disparity d at x where the right image's
// (integer) disparity at x - round(d) is within max_diff of round(d), else -1.
#include "common.wgsl"

struct Params { w: u32, h: u32, max_diff: f32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> left: array<f32>;
@group(0) @binding(2) var<storage, read> right: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.w * params.h) { return; }
    let x = i32(i % params.w);
    let d = left[i];
    if (d < 0.0) { out[i] = -1.0; return; }
    let di = floor(d + 0.5);
    let xr = x - i32(di);
    var v = -1.0;
    if (xr >= 0 && abs(di - f32(right[i - u32(x) + u32(xr)])) <= params.max_diff) { v = d; }
    out[i] = v;
}
