// The products of a Winograd convolution on subgroups (src/ops/conv/winograd_gpu.rs):
// M[ξ, oc, t] = Σ_ic U[ξ, oc, ic] V[ξ, ic, t] for the tiles of one block, shaped as
// conv_tiled.wgsl's 1x1 kernel. A launch covers `blocks` consecutive (ξ, block of 16
// output channels) pairs from `pair0` over all input channels; every pair has
// `per_block` threads, a multiple of the subgroup size (a workgroup may serve several
// pairs, a subgroup serves one), each thread its 16 channels x 4 tiles (one vec4 of V
// a step). The weights of the launch's pairs are the uniform array `w`, [pair, ic, 16]
// (the op runs winograd_gemm4.wgsl where they do not fit).
#include "common.wgsl"
#include "conv_acc.wgsl"

struct Params {
    // Input and output channels of the conv; vec4s per row of V and M; live vec4
    // columns (the block's tiles / 4).
    ic: u32, oc: u32, stride4: u32, n4: u32,
    // First pair, output-channel blocks per ξ, pairs in this launch, threads per pair.
    pair0: u32, n_ob: u32, blocks: u32, per_block: u32,
}

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 2>;
// V [ξ, ic, stride4] in the executor's scratch texture (Bind::Scratch): on llvmpipe a
// texel fetch is one vector gather where a storage load loops over the lanes.
@group(0) @binding(1) var v: texture_2d<f32>;
// Binding 2: the uniform weight array `w` (conv_acc.wgsl).
// M [ξ, oc, stride4] in the second scratch texture: the output transform reads it by
// texel fetches too (3x faster there than storage loads on llvmpipe).
@group(0) @binding(3) var m: texture_storage_2d<rgba32float, write>;

fn read_params(o: u32) -> Params {
    let a = words[o];
    let b = words[o + 1u];
    return Params(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w);
}

@compute @workgroup_size(WG)
fn main(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let params = read_params(uniform_words(th.nwg));
    let t = thread_id(th);
    // Whole subgroups past the last pair leave (per_block is a multiple of their size).
    if (t >= params.blocks * params.per_block) { return; }
    let blk = t / params.per_block;
    let s = t % params.per_block;
    // Threads past the last column run on a clamped one (they supply weights to the
    // others) and store nothing.
    let col = min(s, params.n4 - 1u);
    let pair = params.pair0 + blk;
    let xi = pair / params.n_ob;
    let oc0 = (pair % params.n_ob) * 16u;
    var acc = zero_acc();
    let row0 = xi * params.ic * params.stride4 + col;
    // Four input channels an iteration, as in conv_tiled.wgsl's main_k1 (llvmpipe
    // writes the 64 loop-carried accumulators back under the execution mask at every
    // iteration).
    let wrow = blk * params.ic;
    let ics4 = params.ic & ~3u;
    for (var ci = 0u; ci < ics4; ci += 4u) {
        let w0 = weights(wrow + ci, lane);
        let w1 = weights(wrow + ci + 1u, lane);
        let w2 = weights(wrow + ci + 2u, lane);
        let w3 = weights(wrow + ci + 3u, lane);
        let r = row0 + ci * params.stride4;
        let v0 = textureLoad(v, scratch_at(r), 0);
        let v1 = textureLoad(v, scratch_at(r + params.stride4), 0);
        let v2 = textureLoad(v, scratch_at(r + 2u * params.stride4), 0);
        let v3 = textureLoad(v, scratch_at(r + 3u * params.stride4), 0);
        acc = tap(tap(tap(tap(acc, v0, w0.x, w0.y), v1, w1.x, w1.y), v2, w2.x, w2.y), v3, w3.x, w3.y);
    }
    for (var ci = ics4; ci < params.ic; ci++) {
        let wv = weights(wrow + ci, lane);
        acc = tap(acc, textureLoad(v, scratch_at(row0 + ci * params.stride4), 0), wv.x, wv.y);
    }
    if (s >= params.n4) { return; }
    var accs = array<vec4<f32>, 16>(acc.a0, acc.a1, acc.a2, acc.a3, acc.a4, acc.a5, acc.a6,
        acc.a7, acc.a8, acc.a9, acc.a10, acc.a11, acc.a12, acc.a13, acc.a14, acc.a15);
    for (var o = 0u; o < 16u; o++) {
        let oc = oc0 + o;
        if (oc >= params.oc) { break; }
        textureStore(m, scratch_at((xi * params.oc + oc) * params.stride4 + col), accs[o]);
    }
}
