// Matching cost: the Hamming distance of left and right census bits for disparities
// 0..D, four u8 costs a word (disparity d in byte d % 4 of word d / 4). A right pixel
// left of the image costs INVALID (63). One thread a word of one part of the volume.
#include "common.wgsl"

struct Params { w: u32, d: u32, dw: u32, row0: u32, rows: u32 }

const INVALID: u32 = 63u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> left: array<u32>;
@group(0) @binding(2) var<storage, read> right: array<u32>;
@group(0) @binding(3) var<storage, read_write> cost: array<u32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid);
    if (i >= params.rows * params.w * params.dw) { return; }
    let word = i % params.dw;
    let local = i / params.dw;
    let x = local % params.w;
    let p = (params.row0 + local / params.w) * params.w + x;
    let l = vec2<u32>(left[2u * p], left[2u * p + 1u]);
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
    cost[i] = packed;
}
