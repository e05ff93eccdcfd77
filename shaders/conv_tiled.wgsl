// Direct convolution over three spatial axes, register-blocked, weights shared through
// the subgroup (see src/ops/conv/mod.rs). A launch covers `blocks` blocks of 16 output
// channels; every workgroup works on one block, each thread on its 16 channels x 4
// consecutive outputs along the last axis (64 accumulators).
//
// Per input tap a thread loads its 4 inputs and two weights: lane i of the subgroup
// takes channels i and 8 + i from the uniform array `w`, the other lanes get them by
// subgroupBroadcast. On llvmpipe (a subgroup is the 8 lanes of one SIMD vector) a
// storage load is a loop over the lanes with a bounds check each, a uniform load one
// vector gather, a broadcast a register shuffle: this is where the loads are cheap.
// Needs subgroups of at least 8 invocations, all of them active through the loops
// (threads past the last position run on a clamped one and store nothing); the op falls
// back to conv.wgsl otherwise.
//
// `w` holds [blocks, IC chunk, kd, kh, kw, 16], 64 KiB. The fused epilogue is
// y = relu(conv(x) + bias + residual), as in conv.wgsl; input-channel chunks and parts
// after the first accumulate onto the output and only the last applies the epilogue.
// With an f16 output the partial sums of a block go through the f32 scratch `part`
// ([16, positions]) instead (`partial`), so that accumulation stays f32.
#include "common.wgsl"
#include "conv_geom.wgsl"
#include "conv_acc.wgsl"
#dtype XT 1
#dtype RT 4
#dtype YT 5
#dtype X4T 6

struct Params {
    g: ConvGeom,
    // First output channel of this launch's first block, first input channel of its
    // chunk; blocks of 16 channels in this launch, threads per block (whole workgroups,
    // so every workgroup works on one block).
    oc0: u32, ic0: u32, blocks: u32, per_block: u32,
    accumulate: u32, epilogue: u32, relu: u32, residual: u32,
    partial: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
// Binding 2: the uniform weight array `w` (conv_acc.wgsl).
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> res: array<RT>;
@group(0) @binding(5) var<storage, read_write> y: array<YT>;
// The input again, as vec4s, for rows that start on a multiple of 4 (ALIGNED).
@group(0) @binding(6) var<storage, read> x4: array<vec4<X4T>>;
// Partial sums of one block of 16 channels when `partial` (an f16 output).
@group(0) @binding(7) var<storage, read_write> part: array<f32>;

// main_k3s1: input rows start on multiples of 4, padding 1 and output width = input
// width, so a thread's 4 central inputs are one aligned vec4.
override ALIGNED: bool = false;

// A thread's channel block (first channel, first weight tap) and output position,
// clamped for threads past the last position (they still supply weights to the others).
struct Pos { live: bool, x0: u32, oy: u32, oz: u32, oc0: u32, wbase: u32 }

fn position(t: u32) -> Pos {
    let blk = t / params.per_block;
    let s = t % params.per_block;
    let owb = (params.g.ow + 3u) / 4u;
    let n_pos = params.g.od * params.g.oh * owb;
    var r = min(s, n_pos - 1u);
    let xb = r % owb;
    r = r / owb;
    let taps = params.g.kd * params.g.kh * params.g.kw;
    return Pos(s < n_pos, xb * 4u, r % params.g.oh, r / params.g.oh,
               params.oc0 + blk * 16u, blk * params.g.ic * taps);
}

// Start of input row (ci, iz, iy) clamped into the tensor, and whether it is inside.
// No early `continue` on padding rows: every lane must reach the broadcasts; padding
// rows read a real row and are masked to zero.
fn input_row(ci: u32, iz: i32, iy: i32) -> vec2<u32> {
    let inside = iz >= 0 && iz < i32(params.g.id) && iy >= 0 && iy < i32(params.g.ih);
    let row = (((params.ic0 + ci) * params.g.id + u32(clamp(iz, 0, i32(params.g.id) - 1))) * params.g.ih
               + u32(clamp(iy, 0, i32(params.g.ih) - 1))) * params.g.iw;
    return vec2<u32>(row, u32(inside));
}

// x[row + i] for i in [0, iw), else 0.
fn x_at(row: vec2<u32>, i: i32) -> f32 {
    let v = f32(x[row.x + u32(clamp(i, 0, i32(params.g.iw) - 1))]);
    return select(0.0, v, row.y != 0u && i >= 0 && i < i32(params.g.iw));
}

fn store(p: Pos, acc: Acc) {
    if (!p.live) { return; }
    let plane = params.g.od * params.g.oh * params.g.ow;
    let out_row = (p.oz * params.g.oh + p.oy) * params.g.ow;
    // An array for the dynamic indexing below.
    var accs = array<vec4<f32>, 16>(acc.a0, acc.a1, acc.a2, acc.a3, acc.a4, acc.a5, acc.a6,
        acc.a7, acc.a8, acc.a9, acc.a10, acc.a11, acc.a12, acc.a13, acc.a14, acc.a15);
    for (var o = 0u; o < 16u; o++) {
        let oc = p.oc0 + o;
        if (oc >= params.g.oc) { break; }
        let b = bias[oc];
        for (var j = 0u; j < 4u; j++) {
            let ox = p.x0 + j;
            if (ox >= params.g.ow) { break; }
            let idx = oc * plane + out_row + ox;
            let pidx = (oc - params.oc0) * plane + out_row + ox;
            var v = accs[o][j];
            if (params.accumulate != 0u) {
                if (params.partial != 0u) { v += part[pidx]; } else { v += f32(y[idx]); }
            }
            if (params.epilogue != 0u) {
                v += b;
                if (params.residual != 0u) { v += f32(res[idx]); }
                if (params.relu != 0u) { v = max(v, 0.0); }
            }
            if (params.partial != 0u && params.epilogue == 0u) {
                part[pidx] = v;
            } else {
                y[idx] = YT(v);
            }
        }
    }
}

// Any kernel size, stride and padding.
@compute @workgroup_size(WG)
fn main(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let ix0 = vec4<i32>(vec4<u32>(p.x0, p.x0 + 1u, p.x0 + 2u, p.x0 + 3u) * params.g.sw) - i32(params.g.pw);
    for (var ci = 0u; ci < params.g.ic; ci++) {
        for (var a = 0u; a < params.g.kd; a++) {
            let iz = i32(p.oz * params.g.sd + a) - i32(params.g.pd);
            for (var b = 0u; b < params.g.kh; b++) {
                let row = input_row(ci, iz, i32(p.oy * params.g.sh + b) - i32(params.g.ph));
                let wrow = ((ci * params.g.kd + a) * params.g.kh + b) * params.g.kw;
                for (var c = 0u; c < params.g.kw; c++) {
                    let ix = ix0 + i32(c);
                    let xv = vec4<f32>(x_at(row, ix.x), x_at(row, ix.y), x_at(row, ix.z), x_at(row, ix.w));
                    let wv = weights(p.wbase + wrow + c, lane);
                    acc = tap(acc, xv, wv.x, wv.y);
                }
            }
        }
    }
    store(p, acc);
}

// Kernel width 3, stride 1 along the last axis: the 6 input values of a row serve all
// three taps (6 loads per row instead of 12).
@compute @workgroup_size(WG)
fn main_k3s1(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let i0 = i32(p.x0) - i32(params.g.pw);
    for (var ci = 0u; ci < params.g.ic; ci++) {
        for (var a = 0u; a < params.g.kd; a++) {
            let iz = i32(p.oz * params.g.sd + a) - i32(params.g.pd);
            for (var b = 0u; b < params.g.kh; b++) {
                let row = input_row(ci, iz, i32(p.oy * params.g.sh + b) - i32(params.g.ph));
                let wrow = ((ci * params.g.kd + a) * params.g.kh + b) * 3u;
                var xa: vec4<f32>;
                var xb: vec2<f32>;
                if (ALIGNED) {
                    // Inputs x0-1 .. x0+4: one vec4 and its two neighbours.
                    let mid = select(vec4<f32>(0.0), vec4<f32>(x4[(row.x + p.x0) / 4u]), row.y != 0u);
                    xa = vec4<f32>(x_at(row, i0), mid.xyz);
                    xb = vec2<f32>(mid.w, x_at(row, i0 + 5));
                } else {
                    xa = vec4<f32>(x_at(row, i0), x_at(row, i0 + 1), x_at(row, i0 + 2), x_at(row, i0 + 3));
                    xb = vec2<f32>(x_at(row, i0 + 4), x_at(row, i0 + 5));
                }
                let w0 = weights(p.wbase + wrow, lane);
                let w1 = weights(p.wbase + wrow + 1u, lane);
                let w2 = weights(p.wbase + wrow + 2u, lane);
                acc = tap(acc, xa, w0.x, w0.y);
                acc = tap(acc, vec4<f32>(xa.yzw, xb.x), w1.x, w1.y);
                acc = tap(acc, vec4<f32>(xa.zw, xb), w2.x, w2.y);
            }
        }
    }
    store(p, acc);
}

// 1x1 kernel, no padding, any stride; with stride 1 the op flattens the spatial axes
// into the last one (od = oh = 1). 4 outputs along the last axis per thread, one
// aligned vec4 of input when ALIGNED (stride 1, positions a multiple of 4).
@compute @workgroup_size(WG)
fn main_k1(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let plane = params.g.id * params.g.ih * params.g.iw;
    let offset = (p.oz * params.g.sd * params.g.ih + p.oy * params.g.sh) * params.g.iw;
    let i0 = i32(p.x0 * params.g.sw);
    let sw = i32(params.g.sw);
    for (var ci = 0u; ci < params.g.ic; ci++) {
        let row = vec2<u32>((params.ic0 + ci) * plane + offset, 1u);
        var xv: vec4<f32>;
        if (ALIGNED) {
            xv = vec4<f32>(x4[(row.x + p.x0) / 4u]);
        } else {
            xv = vec4<f32>(x_at(row, i0), x_at(row, i0 + sw), x_at(row, i0 + 2 * sw),
                           x_at(row, i0 + 3 * sw));
        }
        let wv = weights(p.wbase + ci, lane);
        acc = tap(acc, xv, wv.x, wv.y);
    }
    store(p, acc);
}
