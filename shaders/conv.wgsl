// Direct convolution over three spatial axes (a 2D conv has depth 1), fused epilogue
// y = relu(conv(x) + bias + residual). Weights are laid out [IC, kd, kh, kw, OC4]
// (OC4 = output channels rounded up to 4) so one vec4 load gives 4 output channels.
// Each thread computes 4 output channels x 4 consecutive outputs along the last axis.
// When the input is split into channel parts, later parts add onto the output
// (accumulate) and only the last applies the epilogue (f32 outputs only).
#include "common.wgsl"
#include "conv_geom.wgsl"
#dtype XT 1
#dtype RT 4
#dtype YT 5

struct Params {
    g: ConvGeom,
    oc4: u32,
    accumulate: u32, epilogue: u32, relu: u32, residual: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> res: array<RT>;
@group(0) @binding(5) var<storage, read_write> y: array<YT>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let t = thread_id(th);
    let owb = (params.g.ow + 3u) / 4u;
    let ocb_n = params.oc4 / 4u;
    let per_oc = params.g.od * params.g.oh * owb;
    if (t >= ocb_n * per_oc) { return; }
    let ocb = t / per_oc;
    var r = t % per_oc;
    let xb = r % owb;
    r = r / owb;
    let oy = r % params.g.oh;
    let oz = r / params.g.oh;
    let x0 = xb * 4u;

    // Input column of each of the 4 outputs at kernel tap 0 (may be negative).
    let ix0 = vec4<i32>(vec4<u32>(x0, x0 + 1u, x0 + 2u, x0 + 3u) * params.g.sw) - i32(params.g.pw);
    let iw = i32(params.g.iw);

    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    let taps = params.g.kd * params.g.kh * params.g.kw;
    for (var ci = 0u; ci < params.g.ic; ci++) {
        for (var a = 0u; a < params.g.kd; a++) {
            let iz = i32(oz * params.g.sd + a) - i32(params.g.pd);
            if (iz < 0 || iz >= i32(params.g.id)) { continue; }
            for (var b = 0u; b < params.g.kh; b++) {
                let iy = i32(oy * params.g.sh + b) - i32(params.g.ph);
                if (iy < 0 || iy >= i32(params.g.ih)) { continue; }
                let row = ((ci * params.g.id + u32(iz)) * params.g.ih + u32(iy)) * params.g.iw;
                let wrow = ((ci * params.g.kd + a) * params.g.kh + b) * params.g.kw;
                for (var c = 0u; c < params.g.kw; c++) {
                    let wv = w[(wrow + c) * ocb_n + ocb];
                    let ix = ix0 + i32(c);
                    let inside = (ix >= vec4<i32>(0)) & (ix < vec4<i32>(iw));
                    let cl = vec4<u32>(clamp(ix, vec4<i32>(0), vec4<i32>(iw - 1)));
                    let xv = select(vec4<f32>(0.0),
                                    vec4<f32>(f32(x[row + cl.x]), f32(x[row + cl.y]), f32(x[row + cl.z]), f32(x[row + cl.w])),
                                    inside);
                    acc0 += xv.x * wv;
                    acc1 += xv.y * wv;
                    acc2 += xv.z * wv;
                    acc3 += xv.w * wv;
                }
            }
        }
    }
    let accs = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    let plane = params.g.od * params.g.oh * params.g.ow;
    let b4 = bias[ocb];
    for (var j = 0u; j < 4u; j++) {
        let ox = x0 + j;
        if (ox >= params.g.ow) { break; }
        for (var o = 0u; o < 4u; o++) {
            let oc = ocb * 4u + o;
            if (oc >= params.g.oc) { break; }
            let idx = oc * plane + (oz * params.g.oh + oy) * params.g.ow + ox;
            var v = accs[j][o];
            if (params.accumulate != 0u) { v += f32(y[idx]); }
            if (params.epilogue != 0u) {
                v += b4[o];
                if (params.residual != 0u) { v += f32(res[idx]); }
                if (params.relu != 0u) { v = max(v, 0.0); }
            }
            y[idx] = YT(v);
        }
    }
}
