// Stages a 1x1 convolution's input for conv_tiled.wgsl's main_k1 with TEX (see
// src/ops/conv/launches.rs): texel (ci, s - s0) of the executor's scratch texture is
// the 4 inputs of output column s (4 consecutive outputs of one row, as conv_tiled's
// `position` counts them; zero past the row's end) of input channel ic0 + ci, any
// stride. The products then read each input once a block of 16 output channels by a
// texel fetch instead of a storage load. With FLAT_OUT (a strided 1x1 conv whose
// products run on the output positions flattened into one row) column s is output
// positions 4 s .. 4 s + 3 of that row, each mapped back to its (z, y, x) and input.
#include "common.wgsl"
#include "conv_geom.wgsl"
#dtype XT 1
#dtype X4T 3

struct Params {
    g: ConvGeom,
    // First input channel of the chunk (within the bound part), its channels; the
    // launch's columns, `ns` from `s0`.
    ic0: u32, ics: u32, s0: u32, ns: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var staged: texture_storage_2d<rgba32float, write>;
// The input again as vec4s, for ALIGNED_ROWS.
@group(0) @binding(3) var<storage, read> x4: array<vec4<X4T>>;
override FLAT_OUT: bool = false;
// main, stride 1 along x and every row starting on a vec4: a column's 4 inputs are
// one vec4 of the input (one load, not 4: each a loop over the lanes on llvmpipe).
override ALIGNED_ROWS: bool = false;

// Input element of output (oz, oy, ox) in the chunk's channel ic0 + ci (1x1 kernel).
fn input_index(ci: u32, oz: u32, oy: u32, ox: u32) -> u32 {
    let g = params.g;
    return (((params.ic0 + ci) * g.id + oz * g.sd) * g.ih + oy * g.sh) * g.iw + ox * g.sw;
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.ics * params.ns) { return; }
    let g = params.g;
    let ci = i / params.ns;
    let s = params.s0 + i % params.ns;
    if (FLAT_OUT) {
        let n = g.od * g.oh * g.ow;
        var v = vec4<f32>(0.0);
        for (var j = 0u; j < 4u; j++) {
            let o = s * 4u + j;
            let oz = o / (g.oh * g.ow);
            let oy = (o / g.ow) % g.oh;
            let ox = o % g.ow;
            if (o < n) { v[j] = f32(x[input_index(ci, oz, oy, ox)]); }
        }
        textureStore(staged, scratch_at(i), v);
        return;
    }
    let owb = (g.ow + 3u) / 4u;
    let xb = s % owb;
    let r = s / owb;
    var v = vec4<f32>(0.0);
    if (ALIGNED_ROWS) {
        v = vec4<f32>(x4[input_index(ci, r / g.oh, r % g.oh, xb * 4u) / 4u]);
        // Past the row's last output: zero.
        let live = vec4<u32>(xb * 4u) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(g.ow);
        textureStore(staged, scratch_at(i), select(vec4<f32>(0.0), v, live));
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let ox = xb * 4u + j;
        if (ox < g.ow) { v[j] = f32(x[input_index(ci, r / g.oh, r % g.oh, ox)]); }
    }
    textureStore(staged, scratch_at(i), v);
}

// Stages a window convolution's input for conv_tiled.wgsl's TEX_TAPS: texel
// ((r * kw + c) * owb + xb) of the executor's scratch texture, r = (ci * id + iz) * ih
// + iy an input row of the chunk's channel ic0 + ci, is the 4 inputs that kernel tap c
// of output column block xb reads from that row: x[(4 xb + j) sw - pw + c], j = 0..3
// (zero outside the row or past the last output). The products then fetch one texel a
// tap where they fetched up to 4 single inputs (a stride-2 3x3 row: 3 texels, not 9).
@compute @workgroup_size(WG)
fn main_taps(th: Thread) {
    let i = thread_id(th);
    let g = params.g;
    let owb = (g.ow + 3u) / 4u;
    let rows = params.ics * g.id * g.ih;
    if (i >= rows * g.kw * owb) { return; }
    let xb = i % owb;
    let c = (i / owb) % g.kw;
    let r = i / (owb * g.kw);
    let row = (params.ic0 * g.id * g.ih + r) * g.iw;
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let ox = xb * 4u + j;
        let ix = i32(ox * g.sw + c) - i32(g.pw);
        if (ox < g.ow && ix >= 0 && ix < i32(g.iw)) { v[j] = f32(x[row + u32(ix)]); }
    }
    textureStore(staged, scratch_at(i), v);
}
