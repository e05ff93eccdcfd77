// The 16 x 4 accumulator block of the subgroup kernels (conv_tiled.wgsl,
// winograd_gemm.wgsl): 16 output channels x 4 outputs a thread, the 16 weights of a
// step loaded by lanes 0..7 (channels lane and 8 + lane) from the uniform array `w`
// (binding 2 of both kernels) and shared by subgroupBroadcast.

// The weights of the launch: 16 output channels a step, 64 KiB: f32 bits, or with
// HALF_W two f16 a word (the Winograd GEMM of an f16-storage conv), twice as many.
@group(0) @binding(2) var<uniform> w: array<vec4<u32>, 4096>;
override HALF_W: bool = false;

// The 16 accumulator rows (output channels) x 4 columns (outputs along the last axis),
// a struct passed by value so that it stays in registers.
struct Acc {
    a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>,
    a4: vec4<f32>, a5: vec4<f32>, a6: vec4<f32>, a7: vec4<f32>,
    a8: vec4<f32>, a9: vec4<f32>, a10: vec4<f32>, a11: vec4<f32>,
    a12: vec4<f32>, a13: vec4<f32>, a14: vec4<f32>, a15: vec4<f32>,
}

fn zero_acc() -> Acc {
    let z = vec4<f32>(0.0);
    return Acc(z, z, z, z, z, z, z, z, z, z, z, z, z, z, z, z);
}

// One kernel tap: acc.a<o> += w[o] * xv, the 16 weights taken from lanes 0..7 of wl / wh.
fn tap(acc_in: Acc, xv: vec4<f32>, wl: f32, wh: f32) -> Acc {
    var acc = acc_in;
    acc.a0 += subgroupBroadcast(wl, 0u) * xv;
    acc.a1 += subgroupBroadcast(wl, 1u) * xv;
    acc.a2 += subgroupBroadcast(wl, 2u) * xv;
    acc.a3 += subgroupBroadcast(wl, 3u) * xv;
    acc.a4 += subgroupBroadcast(wl, 4u) * xv;
    acc.a5 += subgroupBroadcast(wl, 5u) * xv;
    acc.a6 += subgroupBroadcast(wl, 6u) * xv;
    acc.a7 += subgroupBroadcast(wl, 7u) * xv;
    acc.a8 += subgroupBroadcast(wh, 0u) * xv;
    acc.a9 += subgroupBroadcast(wh, 1u) * xv;
    acc.a10 += subgroupBroadcast(wh, 2u) * xv;
    acc.a11 += subgroupBroadcast(wh, 3u) * xv;
    acc.a12 += subgroupBroadcast(wh, 4u) * xv;
    acc.a13 += subgroupBroadcast(wh, 5u) * xv;
    acc.a14 += subgroupBroadcast(wh, 6u) * xv;
    acc.a15 += subgroupBroadcast(wh, 7u) * xv;
    return acc;
}

// This lane's weights of tap `i` of the chunk: channel lane%8 (wl) and 8 + lane%8 (wh).
fn weights(i: u32, lane: u32) -> vec2<f32> {
    let wi = i * 16u + (lane & 7u);
    if (HALF_W) {
        // Weight wi is the half wi & 1 of word wi / 2; channel 8 + c is 4 words on.
        let s = wi & 1u;
        let lo = unpack2x16float(w[wi >> 3u][(wi >> 1u) & 3u]);
        let hi = unpack2x16float(w[(wi + 8u) >> 3u][((wi + 8u) >> 1u) & 3u]);
        return vec2<f32>(lo[s], hi[s]);
    }
    return vec2<f32>(bitcast<f32>(w[wi >> 2u][wi & 3u]), bitcast<f32>(w[(wi >> 2u) + 2u][wi & 3u]));
}
