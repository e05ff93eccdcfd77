// The products of a Winograd convolution without subgroups (src/ops/conv/winograd_gpu.rs):
// M[ξ, oc, t] = Σ_ic U[ξ, oc, ic] V[ξ, ic, t] for the tiles of one block, positions
// `xi0..xi0 + n_xi` in one launch. Each thread computes 4 output channels x 4 tiles of
// one ξ from a vec4 of U (4 channels; `u` holds the launch's ξ as [ξ, ic, oc4]) and a
// vec4 of V a step.
#include "common.wgsl"
#include "gemm.wgsl"

struct Params {
    // Input and output channels, output channels / 4 rounded up, ξ positions of the
    // launch; vec4s per row of V and M, live vec4 columns (the block's tiles / 4), the
    // launch's first ξ.
    ic: u32, oc: u32, oc4: u32, n_xi: u32,
    stride4: u32, n4: u32, xi0: u32, pad0: u32,
}

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 2>;
// V [ξ, ic, stride4] in the executor's scratch texture (Bind::Scratch).
@group(0) @binding(1) var v: texture_2d<f32>;
// [launch ξ, ic, oc4] vec4s: f32 bits, or with HALF_U f16 (an f16-storage conv), two
// vec4s a vec4 of words.
@group(0) @binding(2) var<storage, read> u: array<vec4<u32>>;
override HALF_U: bool = false;

fn u_at(k: u32) -> vec4<f32> {
    if (HALF_U) {
        let q = u[k >> 1u];
        let s = (k & 1u) * 2u;
        return vec4<f32>(unpack2x16float(q[s]), unpack2x16float(q[s + 1u]));
    }
    return bitcast<vec4<f32>>(u[k]);
}
// M [ξ, oc, stride4] in the second scratch texture (winograd_gemm.wgsl).
@group(0) @binding(3) var m: texture_storage_2d<rgba32float, write>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let o = uniform_words(th.nwg);
    let a = words[o];
    let b = words[o + 1u];
    let params = Params(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w);
    let t = thread_id(th);
    let per_xi = params.oc4 * params.n4;
    if (t >= params.n_xi * per_xi) { return; }
    let lxi = t / per_xi;
    let xi = params.xi0 + lxi;
    let oq = (t % per_xi) / params.n4;
    let col = t % params.n4;
    var acc = zero_block();
    let vrow = xi * params.ic * params.stride4 + col;
    let urow = lxi * params.ic * params.oc4 + oq;
    for (var ci = 0u; ci < params.ic; ci++) {
        let wv = u_at(urow + ci * params.oc4);
        let xv = textureLoad(v, scratch_at(vrow + ci * params.stride4), 0);
        acc.r0 += wv.x * xv;
        acc.r1 += wv.y * xv;
        acc.r2 += wv.z * xv;
        acc.r3 += wv.w * xv;
    }
    var rows = array<vec4<f32>, 4>(acc.r0, acc.r1, acc.r2, acc.r3);
    for (var r = 0u; r < 4u; r++) {
        let oc = oq * 4u + r;
        if (oc >= params.oc) { break; }
        textureStore(m, scratch_at((xi * params.oc + oc) * params.stride4 + col), rows[r]);
    }
}
