// f32 <-> f16, one thread per element. f16 tensors are stored as WGSL f16 (two to a
// 32-bit word, element 2i in the low half), so this needs SHADER_F16 like every other
// kernel of the f16 storage mode.
#include "common.wgsl"
#dtype ST 1
#dtype DT 2

struct Params { n: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<ST>;
@group(0) @binding(2) var<storage, read_write> dst: array<DT>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.n) { return; }
    dst[i] = DT(f32(src[i]));
}
