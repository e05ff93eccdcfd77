// Texture check: a disparity is kept where the mean absolute luminance difference of
// the pixel to its 62 census-window neighbours (9x7, borders clamped) reaches
// min_contrast grey levels, i.e. the integer sum reaches 62 x min_contrast; else -1.
// Matches ops::stereo::reference::texture.
#include "common.wgsl"

struct Params { w: u32, h: u32, min_contrast: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> img: array<u32>;
@group(0) @binding(2) var<storage, read> disp: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

#include "stereo_common.wgsl"

// A pixel's luminance, borders clamped (storage arrays cannot be passed to a helper).
fn at(x: i32, y: i32) -> u32 {
    return gray(img[clamped_pixel(x, y, params.w, params.h)]);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.w * params.h) { return; }
    let x = i32(i % params.w);
    let y = i32(i / params.w);
    let c = at(x, y);
    var sum = 0u;
    for (var k = 0u; k < CENSUS_NEIGHBOURS; k++) {
        let d = census_offset(k);
        let n = at(x + d.x, y + d.y);
        sum += max(n, c) - min(n, c);
    }
    var v = disp[i];
    if (sum < params.min_contrast * 62u) { v = -1.0; }
    out[i] = v;
}
