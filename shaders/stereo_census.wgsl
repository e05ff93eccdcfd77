// Census transform of the luminance over a 9x7 window (62 comparisons, centre skipped):
// bit k is set when the k-th neighbour (row-major, borders clamped) is darker than the
// centre. Matches ops::stereo::census_cpu bit for bit.
#include "common.wgsl"

struct Params { w: u32, h: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> img: array<u32>;
@group(0) @binding(2) var<storage, read_write> census: array<u32>;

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
    var bits = vec2<u32>(0u, 0u);
    var k = 0u;
    for (var dy = -3; dy <= 3; dy++) {
        for (var dx = -4; dx <= 4; dx++) {
            if (dx == 0 && dy == 0) { continue; }
            if (at(x + dx, y + dy) < c) {
                if (k < 32u) { bits.x |= 1u << k; } else { bits.y |= 1u << (k - 32u); }
            }
            k++;
        }
    }
    census[2u * i] = bits.x;
    census[2u * i + 1u] = bits.y;
}
