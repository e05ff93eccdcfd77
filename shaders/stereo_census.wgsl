// Census transform of the luminance over a 9x7 window (62 comparisons, centre skipped):
// bit k is set when the k-th neighbour (row-major, borders clamped) is darker than the
// centre. Matches ops::stereo::reference::census bit for bit.
#include "common.wgsl"

struct Params { w: u32, h: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> img: array<u32>;
@group(0) @binding(2) var<storage, read_write> census: array<u32>;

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
    var bits = vec2<u32>(0u, 0u);
    for (var k = 0u; k < CENSUS_NEIGHBOURS; k++) {
        let d = census_offset(k);
        if (at(x + d.x, y + d.y) < c) {
            if (k < 32u) { bits.x |= 1u << k; } else { bits.y |= 1u << (k - 32u); }
        }
    }
    census[2u * i] = bits.x;
    census[2u * i + 1u] = bits.y;
}
