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
#dtype Y4T 8
#dtype R4T 9

struct Params {
    g: ConvGeom,
    // First output channel of this launch's first block, first input channel of its
    // chunk; blocks of 16 channels in this launch, threads per block (whole workgroups,
    // so every workgroup works on one block).
    oc0: u32, ic0: u32, blocks: u32, per_block: u32,
    accumulate: u32, epilogue: u32, relu: u32, residual: u32,
    partial: u32,
    // The launch's output positions (vec4 columns, in the order `position` counts
    // them): `ns` from `s0`.
    s0: u32, ns: u32,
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
// The output and the residual again, as vec4s, for OUT4.
@group(0) @binding(8) var<storage, read_write> y4: array<vec4<Y4T>>;
@group(0) @binding(9) var<storage, read> res4: array<vec4<R4T>>;
// main_k1 with TEX: the input staged by conv_stage.wgsl in the executor's scratch
// texture, texel (ci, s - s0) = the 4 inputs of output column s of channel ci of the
// chunk. llvmpipe fetches a texel with one vector gather where a storage load loops
// over the lanes (ops::launch::Bind::Scratch).
@group(0) @binding(10) var xt: texture_2d<f32>;
override TEX: bool = false;
// The other entries with TEX_PLAIN: the launch's input channels ic0 .. ic0 + ic staged
// by stage_rows.wgsl as they lie in memory, 4 floats a texel, read by texel fetches
// (x_scalar, x_vec) instead of storage loads.
override TEX_PLAIN: bool = false;
// The window entries with TEX_TAPS: the launch's input channels staged by
// conv_stage.wgsl's main_taps, one texel a (input row, kernel tap, column block of 4
// outputs) holding the 4 inputs that tap reads (tap_x): one fetch a tap.
override TEX_TAPS: bool = false;

fn x_scalar(i: u32) -> f32 {
    if (TEX_PLAIN) { return textureLoad(xt, scratch_at(i >> 2u), 0)[i & 3u]; }
    return f32(x[i]);
}

// Four inputs from index 4 i (a multiple of 4).
fn x_vec(i: u32) -> vec4<f32> {
    if (TEX_PLAIN) { return textureLoad(xt, scratch_at(i), 0); }
    return vec4<f32>(x4[i]);
}

// Input rows read as aligned vec4s (x4), as src/ops/conv/schedule.rs decides:
// main_k3s1: rows of a multiple of 4, padding 1 and output width = input width, so a
// thread's 4 central inputs are one vec4; main_k3s2: padding 1 and rows of a multiple
// of 8, so its inputs 2 x0 .. 2 x0 + 7 are two vec4s; main_k1: stride 1 on flattened
// positions of a multiple of 4.
override ALIGNED: bool = false;
// Output rows of a multiple of 4, in a launch that does not step through the f32
// scratch `part` (the op decides; an f16 output's lone launch qualifies): a thread's 4
// outputs are one aligned vec4, stored through y4 and res4 (y and res are then unbound
// dummies, and the other way round without OUT4).
override OUT4: bool = false;

// A thread's channel block (first channel, first weight tap) and output position,
// clamped for threads past the last position (they still supply weights to the others).
// `col`: the clamped position's column within the launch (s - s0).
struct Pos { live: bool, x0: u32, oy: u32, oz: u32, oc0: u32, wbase: u32, col: u32 }

fn position(t: u32) -> Pos {
    let blk = t / params.per_block;
    let s = params.s0 + t % params.per_block;
    let owb = (params.g.ow + 3u) / 4u;
    let end = params.s0 + params.ns;
    let c = min(s, end - 1u);
    var r = c;
    let xb = r % owb;
    r = r / owb;
    let taps = params.g.kd * params.g.kh * params.g.kw;
    return Pos(s < end, xb * 4u, r % params.g.oh, r / params.g.oh,
               params.oc0 + blk * 16u, blk * params.g.ic * taps, c - params.s0);
}

// Start of input row (ci, iz, iy) clamped into the tensor, and whether it is inside.
// No early `continue` on padding rows: every lane must reach the broadcasts; padding
// rows read a real row and are masked to zero.
fn input_row(ci: u32, iz: i32, iy: i32) -> vec2<u32> {
    let inside = iz >= 0 && iz < i32(params.g.id) && iy >= 0 && iy < i32(params.g.ih);
    // The staged channels start at the texture's first texel.
    let c0 = select(params.ic0, 0u, TEX_PLAIN || TEX_TAPS);
    let r = ((c0 + ci) * params.g.id + u32(clamp(iz, 0, i32(params.g.id) - 1))) * params.g.ih
            + u32(clamp(iy, 0, i32(params.g.ih) - 1));
    // TEX_TAPS: the row's first texel (tap_x adds the tap and the column block).
    let row = select(r * params.g.iw, r * params.g.kw * ((params.g.ow + 3u) / 4u), TEX_TAPS);
    return vec2<u32>(row, u32(inside));
}

// TEX_TAPS: the 4 inputs kernel tap c of the thread's outputs reads from `row`
// (input_row), 0 on a padding row.
fn tap_x(row: vec2<u32>, c: u32, p: Pos) -> vec4<f32> {
    let at = row.x + c * ((params.g.ow + 3u) / 4u) + p.x0 / 4u;
    return select(vec4<f32>(0.0), textureLoad(xt, scratch_at(at), 0), row.y != 0u);
}

// TEX_TAPS: the three taps of a width-3 row with this lane's weights w0..w2 (tap order
// 0, 1, 2, as the unstaged paths sum them).
fn taps3(acc: Acc, row: vec2<u32>, p: Pos, w0: vec2<f32>, w1: vec2<f32>, w2: vec2<f32>) -> Acc {
    return tap(tap(tap(acc, tap_x(row, 0u, p), w0.x, w0.y), tap_x(row, 1u, p), w1.x, w1.y),
               tap_x(row, 2u, p), w2.x, w2.y);
}

// x[row + i] for i in [0, iw), else 0.
fn x_at(row: vec2<u32>, i: i32) -> f32 {
    let v = x_scalar(row.x + u32(clamp(i, 0, i32(params.g.iw) - 1)));
    return select(0.0, v, row.y != 0u && i >= 0 && i < i32(params.g.iw));
}

// TEX_PLAIN: inputs i0 .. i0 + 12 of `row` (input_row) from the 4 texels they lie in
// (4 fetches instead of 13), as x_at gives them: 0 outside the row or on a padding row.
// Element 12 is the last vec4's x.
fn plain13(row: vec2<u32>, i0: i32) -> array<vec4<f32>, 4> {
    let e = i32(row.x) + i0;
    let q = e >> 2u;
    let o = u32(e & 3);
    var t: array<vec4<f32>, 5>;
    for (var k = 0; k < 4; k++) {
        let at = q + k;
        t[k] = select(vec4<f32>(0.0), textureLoad(xt, scratch_at(u32(max(at, 0))), 0), at >= 0);
    }
    t[4] = vec4<f32>(0.0);
    var out: array<vec4<f32>, 4>;
    let iw = i32(params.g.iw);
    for (var k = 0; k < 4; k++) {
        let a = t[k];
        let b = t[k + 1];
        let v = select(select(select(a, vec4<f32>(a.yzw, b.x), o == 1u), vec4<f32>(a.zw, b.xy),
                              o == 2u), vec4<f32>(a.w, b.xyz), o == 3u);
        let i = vec4<i32>(i0 + 4 * k) + vec4<i32>(0, 1, 2, 3);
        out[k] = select(vec4<f32>(0.0), v, i >= vec4<i32>(0) & i < vec4<i32>(iw) & vec4<bool>(row.y != 0u));
    }
    return out;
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

// This lane's biases of its block, channels lane % 8 and 8 + lane % 8 (for broadcast:
// every lane of the subgroup calls it).
fn block_bias(p: Pos, lane: u32) -> vec2<f32> {
    let last = params.g.oc - 1u;
    return vec2<f32>(bias[min(p.oc0 + (lane & 7u), last)], bias[min(p.oc0 + 8u + (lane & 7u), last)]);
}

// The block's 16 biases: two loads a lane, broadcast from lanes 0..7 (the lane index of
// a broadcast must be a constant).
fn broadcast_bias(p: Pos, lane: u32) -> array<f32, 16> {
    let bv = block_bias(p, lane);
    let bl = bv.x;
    let bh = bv.y;
    return array<f32, 16>(subgroupBroadcast(bl, 0u), subgroupBroadcast(bl, 1u),
        subgroupBroadcast(bl, 2u), subgroupBroadcast(bl, 3u), subgroupBroadcast(bl, 4u),
        subgroupBroadcast(bl, 5u), subgroupBroadcast(bl, 6u), subgroupBroadcast(bl, 7u),
        subgroupBroadcast(bh, 0u), subgroupBroadcast(bh, 1u), subgroupBroadcast(bh, 2u),
        subgroupBroadcast(bh, 3u), subgroupBroadcast(bh, 4u), subgroupBroadcast(bh, 5u),
        subgroupBroadcast(bh, 6u), subgroupBroadcast(bh, 7u));
}

// Output channel p.oc0 + o of an OUT4 thread: one vec4 load and store each.
fn out4(p: Pos, o: u32, acc: vec4<f32>, b: f32) {
    let oc = p.oc0 + o;
    if (oc >= params.g.oc) { return; }
    let plane = params.g.od * params.g.oh * params.g.ow;
    out4_at((oc * plane + (p.oz * params.g.oh + p.oy) * params.g.ow + p.x0) / 4u, acc, b);
}

// store() for OUT4: vec4 loads and stores; each lane loads two biases and the block's
// 16 are broadcast from lanes 0..7, instead of 16 loads a thread (on llvmpipe each
// storage access is a loop over the lanes). Every lane calls it.
fn store_aligned(p: Pos, acc: Acc, lane: u32) {
    let b = broadcast_bias(p, lane);
    if (!p.live) { return; }
    out4(p, 0u, acc.a0, b[0]); out4(p, 1u, acc.a1, b[1]); out4(p, 2u, acc.a2, b[2]);
    out4(p, 3u, acc.a3, b[3]); out4(p, 4u, acc.a4, b[4]); out4(p, 5u, acc.a5, b[5]);
    out4(p, 6u, acc.a6, b[6]); out4(p, 7u, acc.a7, b[7]); out4(p, 8u, acc.a8, b[8]);
    out4(p, 9u, acc.a9, b[9]); out4(p, 10u, acc.a10, b[10]); out4(p, 11u, acc.a11, b[11]);
    out4(p, 12u, acc.a12, b[12]); out4(p, 13u, acc.a13, b[13]); out4(p, 14u, acc.a14, b[14]);
    out4(p, 15u, acc.a15, b[15]);
}

// main_k1 on flattened positions of an odd count (SHIFT4): a channel's row starts
// r = (oc * positions) % 4 floats into a vec4 of y4, so a thread's 4 outputs straddle
// two vec4s. Each thread stores the vec4 that starts inside its 4 outputs: its last r
// values and the first 4 - r of the next thread's (a subgroup shuffle), one vec4 store
// instead of 4 scalar ones (each a loop over the lanes on llvmpipe). Values whose vec4
// has no owner in the subgroup (the first lane's first 4 - r, the last lane's last r,
// the row's end) are stored singly. The neighbour is checked by its thread index,
// which the shuffle brings along: nothing assumes how lanes map to threads. Every lane
// calls it; only for a launch that does not step through the f32 scratch `part`.
override SHIFT4: bool = false;

// Element e of channel row oc's epilogue with value v, through y4 / res4 one float.
fn out1(e: u32, v_in: f32, b: f32) {
    var v = v_in;
    if (params.accumulate != 0u) { v += f32(y4[e / 4u][e % 4u]); }
    if (params.epilogue != 0u) {
        v += b;
        if (params.residual != 0u) { v += f32(res4[e / 4u][e % 4u]); }
        if (params.relu != 0u) { v = max(v, 0.0); }
    }
    y4[e / 4u][e % 4u] = Y4T(v);
}

// The epilogue of the 4 values of vec4 q of y4.
fn out4_at(q: u32, acc: vec4<f32>, b: f32) {
    var v = acc;
    if (params.accumulate != 0u) { v += vec4<f32>(y4[q]); }
    if (params.epilogue != 0u) {
        v += b;
        if (params.residual != 0u) { v += vec4<f32>(res4[q]); }
        if (params.relu != 0u) { v = max(v, vec4<f32>(0.0)); }
    }
    y4[q] = vec4<Y4T>(v);
}

fn store_shifted(p: Pos, acc: Acc, lane: u32, size: u32, t: u32) {
    let b = broadcast_bias(p, lane);
    let n0 = subgroupShuffleDown(acc.a0, 1u);
    let n1 = subgroupShuffleDown(acc.a1, 1u);
    let n2 = subgroupShuffleDown(acc.a2, 1u);
    let n3 = subgroupShuffleDown(acc.a3, 1u);
    let n4 = subgroupShuffleDown(acc.a4, 1u);
    let n5 = subgroupShuffleDown(acc.a5, 1u);
    let n6 = subgroupShuffleDown(acc.a6, 1u);
    let n7 = subgroupShuffleDown(acc.a7, 1u);
    let n8 = subgroupShuffleDown(acc.a8, 1u);
    let n9 = subgroupShuffleDown(acc.a9, 1u);
    let n10 = subgroupShuffleDown(acc.a10, 1u);
    let n11 = subgroupShuffleDown(acc.a11, 1u);
    let n12 = subgroupShuffleDown(acc.a12, 1u);
    let n13 = subgroupShuffleDown(acc.a13, 1u);
    let n14 = subgroupShuffleDown(acc.a14, 1u);
    let n15 = subgroupShuffleDown(acc.a15, 1u);
    // The neighbours are the threads t - 1 and t + 1 of this block, and live.
    let blk = t / params.per_block;
    let next_t = subgroupShuffleDown(t, 1u);
    let prev_t = subgroupShuffleUp(t, 1u);
    let next_live = subgroupShuffleDown(u32(p.live), 1u) != 0u;
    let nb = vec2<bool>(lane + 1u < size && next_t == t + 1u && next_t / params.per_block == blk
                        && next_live,
                        lane > 0u && prev_t + 1u == t && prev_t / params.per_block == blk);
    if (!p.live) { return; }
    shift_row(p, 0u, acc.a0, n0, b[0], nb); shift_row(p, 1u, acc.a1, n1, b[1], nb);
    shift_row(p, 2u, acc.a2, n2, b[2], nb); shift_row(p, 3u, acc.a3, n3, b[3], nb);
    shift_row(p, 4u, acc.a4, n4, b[4], nb); shift_row(p, 5u, acc.a5, n5, b[5], nb);
    shift_row(p, 6u, acc.a6, n6, b[6], nb); shift_row(p, 7u, acc.a7, n7, b[7], nb);
    shift_row(p, 8u, acc.a8, n8, b[8], nb); shift_row(p, 9u, acc.a9, n9, b[9], nb);
    shift_row(p, 10u, acc.a10, n10, b[10], nb); shift_row(p, 11u, acc.a11, n11, b[11], nb);
    shift_row(p, 12u, acc.a12, n12, b[12], nb); shift_row(p, 13u, acc.a13, n13, b[13], nb);
    shift_row(p, 14u, acc.a14, n14, b[14], nb); shift_row(p, 15u, acc.a15, n15, b[15], nb);
}

// store_shifted() for channel p.oc0 + o: this thread's values m, the next thread's nx;
// nb: (the next thread is this block's t + 1 and live, the previous is its t - 1).
fn shift_row(p: Pos, o: u32, m: vec4<f32>, nx: vec4<f32>, b: f32, nb: vec2<bool>) {
    let oc = p.oc0 + o;
    if (oc >= params.g.oc) { return; }
    let n = params.g.ow;
    let x0 = p.x0;
    let base = oc * n;
    let r = base % 4u;
    if (r == 0u) {
        if (x0 + 4u <= n) {
            out4_at((base + x0) / 4u, m, b);
        } else {
            for (var j = 0u; j < n - x0; j++) { out1(base + x0 + j, m[j], b); }
        }
        return;
    }
    // The next thread's first 4 - r values complete the vec4 from x0 + 4 - r when they
    // are all in the row; else each of this thread's last r values goes alone.
    let s = 4u - r;
    if (nb.x && x0 + 4u + s <= n) {
        var v = vec4<f32>(m.yzw, nx.x);
        if (r == 2u) { v = vec4<f32>(m.zw, nx.xy); }
        if (r == 1u) { v = vec4<f32>(m.w, nx.xyz); }
        out4_at((base + x0 + s) / 4u, v, b);
    } else {
        for (var j = s; j < 4u; j++) {
            if (x0 + j < n) { out1(base + x0 + j, m[j], b); }
        }
    }
    // This thread's first 4 - r values: the previous thread stored them unless it had
    // none to pair them with (these are not all in the row) or is not in the subgroup.
    if (!nb.y || x0 + s > n) {
        for (var j = 0u; j < s; j++) {
            if (x0 + j < n) { out1(base + x0 + j, m[j], b); }
        }
    }
}

// store_aligned() with OUT4, else store(). Every lane calls it.
fn store_any(p: Pos, acc: Acc, lane: u32) {
    if (OUT4) { store_aligned(p, acc, lane); } else { store(p, acc); }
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
                    var xv: vec4<f32>;
                    if (TEX_TAPS) {
                        xv = tap_x(row, c, p);
                    } else {
                        xv = vec4<f32>(x_at(row, ix.x), x_at(row, ix.y), x_at(row, ix.z), x_at(row, ix.w));
                    }
                    let wv = weights(p.wbase + wrow + c, lane);
                    acc = tap(acc, xv, wv.x, wv.y);
                }
            }
        }
    }
    store_any(p, acc, lane);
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
                let w0 = weights(p.wbase + wrow, lane);
                let w1 = weights(p.wbase + wrow + 1u, lane);
                let w2 = weights(p.wbase + wrow + 2u, lane);
                if (TEX_TAPS) {
                    acc = taps3(acc, row, p, w0, w1, w2);
                    continue;
                }
                var xa: vec4<f32>;
                var xb: vec2<f32>;
                if (ALIGNED) {
                    // Inputs x0-1 .. x0+4: one vec4 and its two neighbours.
                    let mid = select(vec4<f32>(0.0), x_vec((row.x + p.x0) / 4u), row.y != 0u);
                    xa = vec4<f32>(x_at(row, i0), mid.xyz);
                    xb = vec2<f32>(mid.w, x_at(row, i0 + 5));
                } else {
                    xa = vec4<f32>(x_at(row, i0), x_at(row, i0 + 1), x_at(row, i0 + 2), x_at(row, i0 + 3));
                    xb = vec2<f32>(x_at(row, i0 + 4), x_at(row, i0 + 5));
                }
                acc = tap(acc, xa, w0.x, w0.y);
                acc = tap(acc, vec4<f32>(xa.yzw, xb.x), w1.x, w1.y);
                acc = tap(acc, vec4<f32>(xa.zw, xb), w2.x, w2.y);
            }
        }
    }
    store_any(p, acc, lane);
}

// Kernel width 3, stride 2 along the last axis: the 9 input values of a row serve all
// three taps (9 loads instead of 12; with ALIGNED one value and two vec4s), and the
// three taps run in one iteration.
@compute @workgroup_size(WG)
fn main_k3s2(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let i0 = i32(p.x0 * 2u) - i32(params.g.pw);
    for (var ci = 0u; ci < params.g.ic; ci++) {
        for (var a = 0u; a < params.g.kd; a++) {
            let iz = i32(p.oz * params.g.sd + a) - i32(params.g.pd);
            for (var b = 0u; b < params.g.kh; b++) {
                let row = input_row(ci, iz, i32(p.oy * params.g.sh + b) - i32(params.g.ph));
                let wrow = ((ci * params.g.kd + a) * params.g.kh + b) * 3u;
                let w0 = weights(p.wbase + wrow, lane);
                let w1 = weights(p.wbase + wrow + 1u, lane);
                let w2 = weights(p.wbase + wrow + 2u, lane);
                if (TEX_TAPS) {
                    acc = taps3(acc, row, p, w0, w1, w2);
                    continue;
                }
                // Inputs i0 .. i0 + 8: first (i0), lo (i0 + 1 .. i0 + 4), hi (i0 + 5 .. i0 + 8).
                let first = x_at(row, i0);
                var lo: vec4<f32>;
                var hi: vec4<f32>;
                if (ALIGNED) {
                    // Padding 1: i0 + 1 = 2 x0, a multiple of 8 inside the row.
                    let v = (row.x + 2u * p.x0) / 4u;
                    lo = select(vec4<f32>(0.0), x_vec(v), row.y != 0u);
                    hi = select(vec4<f32>(0.0), x_vec(v + 1u), row.y != 0u);
                } else {
                    lo = vec4<f32>(x_at(row, i0 + 1), x_at(row, i0 + 2), x_at(row, i0 + 3), x_at(row, i0 + 4));
                    hi = vec4<f32>(x_at(row, i0 + 5), x_at(row, i0 + 6), x_at(row, i0 + 7), x_at(row, i0 + 8));
                }
                acc = tap(tap(tap(acc, vec4<f32>(first, lo.y, lo.w, hi.y), w0.x, w0.y),
                              vec4<f32>(lo.x, lo.z, hi.x, hi.z), w1.x, w1.y),
                          vec4<f32>(lo.y, lo.w, hi.y, hi.w), w2.x, w2.y);
            }
        }
    }
    store_any(p, acc, lane);
}

// Kernel width 7, stride 2 along the last axis (the ResNet stem): the 13 input values
// of a row serve all seven taps (13 loads instead of 28), in one iteration.
@compute @workgroup_size(WG)
fn main_k7s2(th: Thread, @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let i0 = i32(p.x0 * 2u) - i32(params.g.pw);
    for (var ci = 0u; ci < params.g.ic; ci++) {
        for (var a = 0u; a < params.g.kd; a++) {
            let iz = i32(p.oz * params.g.sd + a) - i32(params.g.pd);
            for (var b = 0u; b < params.g.kh; b++) {
                let row = input_row(ci, iz, i32(p.oy * params.g.sh + b) - i32(params.g.ph));
                let wr = p.wbase + ((ci * params.g.kd + a) * params.g.kh + b) * 7u;
                let w0 = weights(wr, lane);
                let w1 = weights(wr + 1u, lane);
                let w2 = weights(wr + 2u, lane);
                let w3 = weights(wr + 3u, lane);
                let w4 = weights(wr + 4u, lane);
                let w5 = weights(wr + 5u, lane);
                let w6 = weights(wr + 6u, lane);
                if (TEX_TAPS) {
                    var u = tap(acc, tap_x(row, 0u, p), w0.x, w0.y);
                    u = tap(u, tap_x(row, 1u, p), w1.x, w1.y);
                    u = tap(u, tap_x(row, 2u, p), w2.x, w2.y);
                    u = tap(u, tap_x(row, 3u, p), w3.x, w3.y);
                    u = tap(u, tap_x(row, 4u, p), w4.x, w4.y);
                    u = tap(u, tap_x(row, 5u, p), w5.x, w5.y);
                    acc = tap(u, tap_x(row, 6u, p), w6.x, w6.y);
                    continue;
                }
                // Inputs i0 .. i0 + 12.
                var v0: vec4<f32>;
                var v1: vec4<f32>;
                var v2: vec4<f32>;
                var v3: f32;
                if (TEX_PLAIN) {
                    let r = plain13(row, i0);
                    v0 = r[0];
                    v1 = r[1];
                    v2 = r[2];
                    v3 = r[3].x;
                } else {
                    v0 = vec4<f32>(x_at(row, i0), x_at(row, i0 + 1), x_at(row, i0 + 2), x_at(row, i0 + 3));
                    v1 = vec4<f32>(x_at(row, i0 + 4), x_at(row, i0 + 5), x_at(row, i0 + 6), x_at(row, i0 + 7));
                    v2 = vec4<f32>(x_at(row, i0 + 8), x_at(row, i0 + 9), x_at(row, i0 + 10), x_at(row, i0 + 11));
                    v3 = x_at(row, i0 + 12);
                }
                // Tap c reads inputs c, c + 2, c + 4, c + 6.
                var u = tap(acc, vec4<f32>(v0.x, v0.z, v1.x, v1.z), w0.x, w0.y);
                u = tap(u, vec4<f32>(v0.y, v0.w, v1.y, v1.w), w1.x, w1.y);
                u = tap(u, vec4<f32>(v0.z, v1.x, v1.z, v2.x), w2.x, w2.y);
                u = tap(u, vec4<f32>(v0.w, v1.y, v1.w, v2.y), w3.x, w3.y);
                u = tap(u, vec4<f32>(v1.x, v1.z, v2.x, v2.z), w4.x, w4.y);
                u = tap(u, vec4<f32>(v1.y, v1.w, v2.y, v2.w), w5.x, w5.y);
                acc = tap(u, vec4<f32>(v1.z, v2.x, v2.z, v3), w6.x, w6.y);
            }
        }
    }
    store_any(p, acc, lane);
}

// 1x1 kernel, no padding, any stride; with stride 1 the op flattens the spatial axes
// into the last one (od = oh = 1). 4 outputs along the last axis per thread, one
// aligned vec4 of input when ALIGNED (stride 1, positions a multiple of 4).
@compute @workgroup_size(WG)
fn main_k1(th: Thread, @builtin(subgroup_invocation_id) lane: u32,
           @builtin(subgroup_size) size: u32) {
    let t = thread_id(th);
    // Whole workgroups past the last block leave (uniform over the workgroup).
    if (t >= params.blocks * params.per_block) { return; }
    let p = position(t);
    var acc = zero_acc();
    let plane = params.g.id * params.g.ih * params.g.iw;
    let offset = (p.oz * params.g.sd * params.g.ih + p.oy * params.g.sh) * params.g.iw;
    let i0 = i32(p.x0 * params.g.sw);
    let sw = i32(params.g.sw);
    // Four input channels an iteration: llvmpipe writes a loop-carried variable back
    // under the execution mask at every iteration (64 accumulators: loads, blends and
    // stores), so taps within one iteration are much cheaper than iterations.
    let ic4 = params.g.ic & ~3u;
    for (var ci = 0u; ci < ic4; ci += 4u) {
        let w0 = weights(p.wbase + ci, lane);
        let w1 = weights(p.wbase + ci + 1u, lane);
        let w2 = weights(p.wbase + ci + 2u, lane);
        let w3 = weights(p.wbase + ci + 3u, lane);
        let x0 = k1_input(ci, plane, offset, p, i0, sw);
        let x1 = k1_input(ci + 1u, plane, offset, p, i0, sw);
        let x2 = k1_input(ci + 2u, plane, offset, p, i0, sw);
        let x3 = k1_input(ci + 3u, plane, offset, p, i0, sw);
        acc = tap(tap(tap(tap(acc, x0, w0.x, w0.y), x1, w1.x, w1.y), x2, w2.x, w2.y), x3, w3.x, w3.y);
    }
    for (var ci = ic4; ci < params.g.ic; ci++) {
        let wv = weights(p.wbase + ci, lane);
        acc = tap(acc, k1_input(ci, plane, offset, p, i0, sw), wv.x, wv.y);
    }
    if (SHIFT4) { store_shifted(p, acc, lane, size, t); } else { store_any(p, acc, lane); }
}

// main_k1's 4 inputs of channel ci.
fn k1_input(ci: u32, plane: u32, offset: u32, p: Pos, i0: i32, sw: i32) -> vec4<f32> {
    if (TEX) {
        return textureLoad(xt, scratch_at(ci * params.ns + p.col), 0);
    }
    let row = vec2<u32>((params.ic0 + ci) * plane + offset, 1u);
    if (ALIGNED) {
        return vec4<f32>(x4[(row.x + p.x0) / 4u]);
    }
    return vec4<f32>(x_at(row, i0), x_at(row, i0 + sw), x_at(row, i0 + 2 * sw),
                     x_at(row, i0 + 3 * sw));
}
