// TPV aggregation + fusion + similarity (SPEC §4.4), one thread per voxel.
#include "common.wgsl"
#dtype WT 1
#dtype XYT 2
#dtype YZT 3
#dtype ZXT 4
#dtype VT 5
#dtype TT 6
#dtype FT 7

struct Params { c: u32, x: u32, y: u32, z: u32, cosine: u32, keep_tpv: u32 }

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 2>;
@group(0) @binding(1) var<storage, read> w: array<WT>;       // [3, X, Y, Z]
@group(0) @binding(2) var<storage, read> f_xy: array<XYT>;   // [C, X, Y]
@group(0) @binding(3) var<storage, read> f_yz: array<YZT>;   // [C, Y, Z]
@group(0) @binding(4) var<storage, read> f_zx: array<ZXT>;   // [C, X, Z]
@group(0) @binding(5) var<storage, read> f_voxel: array<VT>; // [C, X, Y, Z]
@group(0) @binding(6) var<storage, read_write> f_tpv: array<TT>;   // with keep_tpv
@group(0) @binding(7) var<storage, read_write> f_fused: array<FT>;
@group(0) @binding(8) var<storage, read_write> m_sim: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let o = uniform_words(th.nwg);
    let a = words[o];
    let b = words[o + 1u];
    let params = Params(a.x, a.y, a.z, a.w, b.x, b.y);
    let v = thread_id(th);
    let nv = params.x * params.y * params.z;
    if (v >= nv) { return; }
    let x = v / (params.y * params.z);
    let y = (v / params.z) % params.y;
    let z = v % params.z;
    let w0 = f32(w[v]);
    let w1 = f32(w[nv + v]);
    let w2 = f32(w[2u * nv + v]);
    var dot = 0.0;
    var na = 0.0;
    var nb = 0.0;
    for (var c = 0u; c < params.c; c++) {
        let t = w0 * f32(f_xy[(c * params.x + x) * params.y + y])
              + w1 * f32(f_yz[(c * params.y + y) * params.z + z])
              + w2 * f32(f_zx[(c * params.x + x) * params.z + z]);
        let a = f32(f_voxel[c * nv + v]);
        if (params.keep_tpv != 0u) { f_tpv[c * nv + v] = TT(t); }
        f_fused[c * nv + v] = FT(a + t);
        dot += a * t;
        na += a * a;
        nb += t * t;
    }
    if (params.cosine != 0u) {
        m_sim[v] = dot / max(sqrt(na) * sqrt(nb), 1e-8);
    } else {
        m_sim[v] = dot;
    }
}
