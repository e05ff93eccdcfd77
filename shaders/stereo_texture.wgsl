// Texture check: a disparity is kept where the mean absolute luminance difference of
// the pixel to its 62 census-window neighbours (9x7, borders clamped) reaches
// min_contrast grey levels, i.e. the integer sum reaches 62 x min_contrast; else -1.
// Matches ops::stereo::texture_cpu.
#include "common.wgsl"

struct Params { w: u32, h: u32, min_contrast: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> img: array<u32>;
@group(0) @binding(2) var<storage, read> disp: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

#include "stereo_common.wgsl"

// A pixel's luminance, borders clamped (storage arrays cannot be passed to a helper).
fn at(x: i32, y: i32) -> u32 {
    let cx = u32(clamp(x, 0, i32(params.w) - 1));
    let cy = u32(clamp(y, 0, i32(params.h) - 1));
    return gray(img[cy * params.w + cx]);
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid);
    if (i >= params.w * params.h) { return; }
    let x = i32(i % params.w);
    let y = i32(i / params.w);
    let c = at(x, y);
    var sum = 0u;
    for (var dy = -3; dy <= 3; dy++) {
        for (var dx = -4; dx <= 4; dx++) {
            let n = at(x + dx, y + dy);
            sum += max(n, c) - min(n, c);
        }
    }
    var v = disp[i];
    if (sum < params.min_contrast * 62u) { v = -1.0; }
    out[i] = v;
}
