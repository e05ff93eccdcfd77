// Stages rows of a tensor in the executor's scratch texture (ops::launch::Bind::Scratch),
// 4 floats a texel: float l of the staged tensor, row r = l / len, element e = l % len,
// is x[src0 + r * stride + e] (zero past the last row). The voxel head stages an
// x-slab of F_fused this way (rows: channels; len: the slab's sx * Y * Z values).
#include "common.wgsl"
#dtype XT 1

struct Params { rows: u32, len: u32, stride: u32, src0: u32 }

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
    textureStore(staged, scratch_at(i), v);
}
