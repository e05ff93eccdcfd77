// Image normalisation: crop [0, h) x [0, w) of packed RGB pixels (r | g << 8 | b << 16),
// x / 255, then (x - mean) / std with the ImageNet constants -> [3, h, w].
#include "common.wgsl"

struct Params { w0: u32, h: u32, w: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> px: array<u32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;


@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    let plane = params.h * params.w;
    if (i >= 3u * plane) { return; }
    let c = i / plane;
    let r = (i % plane) / params.w;
    let col = i % params.w;
    var mean = array<f32, 3>(0.485, 0.456, 0.406);
    var stdev = array<f32, 3>(0.229, 0.224, 0.225);
    let v = f32((px[r * params.w0 + col] >> (8u * c)) & 255u) / 255.0;
    y[i] = (v - mean[c]) / stdev[c];
}
