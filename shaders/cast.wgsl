// f32 <-> f16. f16 tensors are packed two to a u32 word, element 2i in the low half.
#include "common.wgsl"

struct Params { n: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

// One thread per output word: packs elements 2i and 2i+1.
@compute @workgroup_size(WG)
fn to_f16(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid);
    if (2u * i >= params.n) { return; }
    let lo = bitcast<f32>(src[2u * i]);
    var hi = 0.0;
    if (2u * i + 1u < params.n) { hi = bitcast<f32>(src[2u * i + 1u]); }
    dst[i] = pack2x16float(vec2<f32>(lo, hi));
}

// One thread per output element.
@compute @workgroup_size(WG)
fn to_f32(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid);
    if (i >= params.n) { return; }
    let pair = unpack2x16float(src[i / 2u]);
    dst[i] = bitcast<u32>(pair[i % 2u]);
}
