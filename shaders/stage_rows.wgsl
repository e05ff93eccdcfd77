// Stages rows of a tensor in the executor's scratch texture (ops::launch::Bind::Scratch),
// 4 floats a texel: float l of the staged tensor, row r = l / len, element e = l % len,
// is x[src0 + r * stride + e] (zero past the last row). The voxel head stages an
// x-slab of F_fused this way (rows: channels; len: the slab's sx * Y * Z values), or
// with `channels` four rows at a time: texel t holds element e = t / (rows / 4) of
// rows 4 g .. 4 g + 3, g = t % (rows / 4) (rows a multiple of 4), so that the head
// fetches four channels of one voxel at once. Both write from texel dst0 on (the
// head stages F_exp after its widest slab).
#include "common.wgsl"
#dtype XT 1

struct Params { rows: u32, len: u32, stride: u32, src0: u32, dst0: u32, pad0: u32, pad1: u32, pad2: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var staged: texture_storage_2d<rgba32float, write>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    let total = params.rows * params.len;
    if (i * 4u >= total) { return; }
    var v = vec4<f32>(0.0);
    for (var q = 0u; q < 4u; q++) {
        let l = i * 4u + q;
        if (l < total) {
            v[q] = f32(x[params.src0 + (l / params.len) * params.stride + l % params.len]);
        }
    }
    textureStore(staged, scratch_at(params.dst0 + i), v);
}

@compute @workgroup_size(WG)
fn channels(th: Thread) {
    let i = thread_id(th);
    let groups = params.rows / 4u;
    if (i >= groups * params.len) { return; }
    let e = i / groups;
    let r = (i % groups) * 4u;
    var v = vec4<f32>(0.0);
    for (var q = 0u; q < 4u; q++) {
        v[q] = f32(x[params.src0 + (r + q) * params.stride + e]);
    }
    textureStore(staged, scratch_at(params.dst0 + i), v);
}
