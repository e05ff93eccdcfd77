// Matching cost: the Hamming distance of left and right census bits for disparities
// 0..D, four u8 costs a word (disparity d in byte d % 4 of word d / 4). A right pixel
// left of the image costs INVALID (63), for one part (band of rows) of the volume.
#include "common.wgsl"

struct Params { w: u32, d: u32, dw: u32, row0: u32, rows: u32 }

const INVALID: u32 = 63u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> left: array<u32>;
@group(0) @binding(2) var<storage, read> right: array<u32>;
@group(0) @binding(3) var<storage, read_write> cost: array<u32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    // One thread a pixel: its left census is loaded once and the right census words it
    // compares are contiguous (x, x - 1, ...).
    let local = thread_id(th);
    if (local >= params.rows * params.w) { return; }
    let x = local % params.w;
    let p = params.row0 * params.w + local;
    let l = vec2<u32>(left[2u * p], left[2u * p + 1u]);
    let out = local * params.dw;
    for (var word = 0u; word < params.dw; word++) {
        var packed = 0u;
        for (var k = 0u; k < 4u; k++) {
            let d = 4u * word + k;
            if (d >= params.d) { break; }
            var c = INVALID;
            if (x >= d) {
                let q = p - d;
                c = countOneBits(l.x ^ right[2u * q]) + countOneBits(l.y ^ right[2u * q + 1u]);
            }
            packed |= c << (8u * k);
        }
        cost[out + word] = packed;
    }
}
