// Direct convolution over three spatial axes, register-blocked, with the weights
// shared through the subgroup: every thread of a workgroup works on the same block of
// 8 output channels, and computes 8 channels x 4 consecutive outputs along the last
// axis (32 accumulators). Per input tap a thread loads its 4 input values and ONE
// weight (lane i of the subgroup loads channel i of the block), then takes the 8
// weights of the block from lanes 0..7 by subgroupBroadcast. On SIMD-lane hardware
// (llvmpipe, where a subgroup is the 8 lanes of one vector and a storage load is a
// per-lane gather) this cuts the loads per multiply-add 2.5x against conv.wgsl.
// Needs subgroups of at least 8 invocations; the op falls back to conv.wgsl otherwise.
// Weights are laid out [IC, kd, kh, kw, OC8] (OC8 = output channels rounded up to 8).
// The fused epilogue is y = relu(conv(x) + bias + residual), as in conv.wgsl; input
// channel parts after the first accumulate onto the output.
#include "common.wgsl"

struct Params {
    ic: u32, id: u32, ih: u32, iw: u32,
    oc: u32, od: u32, oh: u32, ow: u32,
    kd: u32, kh: u32, kw: u32,
    sd: u32, sh: u32, sw: u32,
    pd: u32, ph: u32, pw: u32,
    // First output channel of this launch's block, first input channel of its chunk.
    oc0: u32, ic0: u32,
    accumulate: u32, epilogue: u32, relu: u32, residual: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<uniform> w: array<vec4<f32>, 4096>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> res: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32,
        @builtin(subgroup_invocation_id) lane: u32) {
    let t = thread_index(wid, nwg, lid);
    let owb = (params.ow + 3u) / 4u;
    let n_pos = params.od * params.oh * owb;
    // Whole workgroups past the positions leave (uniform over the workgroup).
    if (t >= (n_pos + WG - 1u) / WG * WG) { return; }
    // Threads past the last output position still run the loop (their lanes supply
    // weights to the others) on a clamped position and store nothing.
    let s_raw = t;
    let live = s_raw < n_pos;
    var r = min(s_raw, n_pos - 1u);
    let xb = r % owb;
    r = r / owb;
    let oy = r % params.oh;
    let oz = r / params.oh;
    let x0 = xb * 4u;

    let ix0 = vec4<i32>(vec4<u32>(x0, x0 + 1u, x0 + 2u, x0 + 3u) * params.sw) - i32(params.pw);
    let iw = i32(params.iw);
    let my_oc = lane & 7u;

    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0);
    var a5 = vec4<f32>(0.0);
    var a6 = vec4<f32>(0.0);
    var a7 = vec4<f32>(0.0);
    var a8 = vec4<f32>(0.0);
    var a9 = vec4<f32>(0.0);
    var a10 = vec4<f32>(0.0);
    var a11 = vec4<f32>(0.0);
    var a12 = vec4<f32>(0.0);
    var a13 = vec4<f32>(0.0);
    var a14 = vec4<f32>(0.0);
    var a15 = vec4<f32>(0.0);
    for (var ci = 0u; ci < params.ic; ci++) {
        for (var a = 0u; a < params.kd; a++) {
            let iz = i32(oz * params.sd + a) - i32(params.pd);
            let z_in = iz >= 0 && iz < i32(params.id);
            for (var b = 0u; b < params.kh; b++) {
                let iy = i32(oy * params.sh + b) - i32(params.ph);
                // No early `continue` on padding rows: every lane must reach the
                // broadcasts. Padding rows read row 0 and are masked to zero.
                let row_in = z_in && iy >= 0 && iy < i32(params.ih);
                let row = (((params.ic0 + ci) * params.id + u32(clamp(iz, 0, i32(params.id) - 1))) * params.ih
                           + u32(clamp(iy, 0, i32(params.ih) - 1))) * params.iw;
                let wrow = ((ci * params.kd + a) * params.kh + b) * params.kw;
                for (var c = 0u; c < params.kw; c++) {
                    let wi = (wrow + c) * 16u + my_oc;
                    let wl = w[wi >> 2u][wi & 3u];
                    let wh = w[(wi >> 2u) + 2u][wi & 3u];
                    let ix = ix0 + i32(c);
                    let inside = (ix >= vec4<i32>(0)) & (ix < vec4<i32>(iw)) & vec4<bool>(row_in);
                    let cl = vec4<u32>(clamp(ix, vec4<i32>(0), vec4<i32>(iw - 1)));
                    let xv = select(vec4<f32>(0.0),
                                    vec4<f32>(x[row + cl.x], x[row + cl.y], x[row + cl.z], x[row + cl.w]),
                                    inside);
                    a0 += subgroupBroadcast(wl, 0u) * xv;
                    a1 += subgroupBroadcast(wl, 1u) * xv;
                    a2 += subgroupBroadcast(wl, 2u) * xv;
                    a3 += subgroupBroadcast(wl, 3u) * xv;
                    a4 += subgroupBroadcast(wl, 4u) * xv;
                    a5 += subgroupBroadcast(wl, 5u) * xv;
                    a6 += subgroupBroadcast(wl, 6u) * xv;
                    a7 += subgroupBroadcast(wl, 7u) * xv;
                    a8 += subgroupBroadcast(wh, 0u) * xv;
                    a9 += subgroupBroadcast(wh, 1u) * xv;
                    a10 += subgroupBroadcast(wh, 2u) * xv;
                    a11 += subgroupBroadcast(wh, 3u) * xv;
                    a12 += subgroupBroadcast(wh, 4u) * xv;
                    a13 += subgroupBroadcast(wh, 5u) * xv;
                    a14 += subgroupBroadcast(wh, 6u) * xv;
                    a15 += subgroupBroadcast(wh, 7u) * xv;
                }
            }
        }
    }
    if (!live) { return; }
    let accs = array<vec4<f32>, 16>(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15);
    let plane = params.od * params.oh * params.ow;
    let out_row = (oz * params.oh + oy) * params.ow;
    for (var o = 0u; o < 16u; o++) {
        let oc = params.oc0 + o;
        if (oc >= params.oc) { break; }
        let b = bias[oc];
        for (var j = 0u; j < 4u; j++) {
            let ox = x0 + j;
            if (ox >= params.ow) { break; }
            let idx = oc * plane + out_row + ox;
            var v = accs[o][j];
            if (params.accumulate != 0u) { v += y[idx]; }
            if (params.epilogue != 0u) {
                v += b;
                if (params.residual != 0u) { v += res[idx]; }
                if (params.relu != 0u) { v = max(v, 0.0); }
            }
            y[idx] = v;
        }
    }
}
