// FLoSP lifting (SPEC §4.2), one thread per feature voxel: project the voxel centre
// with each frame's M = P2 T_t, keep the frames where it lands in the image, and
// average their bilinear samples (4 taps, zero outside the feature map).
#include "common.wgsl"
#dtype FT 1
#dtype LT 3

struct Params {
    t: u32, c: u32, hf: u32, wf: u32,
    gx: u32, gy: u32, gz: u32,
    img_h: u32, img_w: u32,
    ox: f32, oy: f32, oz: f32,
    vs: f32, stride: f32,
}

const MAX_FRAMES: u32 = 8u;

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 4>;

fn read_params(o: u32) -> Params {
    let a = words[o];
    let b = words[o + 1u];
    let c = words[o + 2u];
    let d = words[o + 3u];
    return Params(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w, c.x,
                  bitcast<f32>(c.y), bitcast<f32>(c.z), bitcast<f32>(c.w),
                  bitcast<f32>(d.x), bitcast<f32>(d.y));
}
@group(0) @binding(1) var<storage, read> feats: array<FT>;    // [T, C, Hf, Wf]
@group(0) @binding(2) var<storage, read> proj: array<f32>;    // [T, 16]
@group(0) @binding(3) var<storage, read_write> lifted: array<LT>; // [C, X, Y, Z]
@group(0) @binding(4) var<storage, read_write> fov: array<u32>;    // [X, Y, Z]
// With TEX: the features staged by stage_rows.wgsl in the executor's scratch texture,
// as they lie (4 values a texel), read by texel fetches instead of storage loads.
@group(0) @binding(5) var feats_t: texture_2d<f32>;
override TEX: bool = false;

fn feat(i: u32) -> f32 {
    if (TEX) { return textureLoad(feats_t, scratch_at(i >> 2u), 0)[i & 3u]; }
    return f32(feats[i]);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let params = read_params(uniform_words(th.nwg));
    let v = thread_id(th);
    let nv = params.gx * params.gy * params.gz;
    if (v >= nv) { return; }
    let vox = vec3<f32>(f32(v / (params.gy * params.gz)), f32((v / params.gz) % params.gy),
                        f32(v % params.gz));
    let p = vec3<f32>(params.ox, params.oy, params.oz) + (vox + 0.5) * params.vs;

    // Per frame: 4 tap indices (into one feature plane) and weights (0 when outside).
    var tap_idx: array<vec4<u32>, MAX_FRAMES>;
    var tap_w: array<vec4<f32>, MAX_FRAMES>;
    var valid: array<bool, MAX_FRAMES>;
    var count = 0u;
    for (var t = 0u; t < params.t; t++) {
        valid[t] = false;
        let b = t * 16u;
        if (proj[b + 12u] == 0.0) { continue; }
        let qx = proj[b] * p.x + proj[b + 1u] * p.y + proj[b + 2u] * p.z + proj[b + 3u];
        let qy = proj[b + 4u] * p.x + proj[b + 5u] * p.y + proj[b + 6u] * p.z + proj[b + 7u];
        let qz = proj[b + 8u] * p.x + proj[b + 9u] * p.y + proj[b + 10u] * p.z + proj[b + 11u];
        let u = qx / qz;
        let w = qy / qz;
        if (!(qz > 0.1 && u >= 0.0 && u < f32(params.img_w) && w >= 0.0 && w < f32(params.img_h))) {
            continue;
        }
        valid[t] = true;
        count += 1u;
        let fx = (u + 0.5) / params.stride - 0.5;
        let fy = (w + 0.5) / params.stride - 0.5;
        let x0 = floor(fx);
        let y0 = floor(fy);
        let ax = fx - x0;
        let ay = fy - y0;
        let xs = vec4<f32>(x0, x0 + 1.0, x0, x0 + 1.0);
        let ys = vec4<f32>(y0, y0, y0 + 1.0, y0 + 1.0);
        let ws = vec4<f32>((1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay);
        let zero = vec4<f32>(0.0);
        let wf = vec4<f32>(f32(params.wf));
        let hf = vec4<f32>(f32(params.hf));
        let inside = (xs >= zero) & (xs < wf) & (ys >= zero) & (ys < hf);
        tap_w[t] = select(vec4<f32>(0.0), ws, inside);
        let xi = vec4<u32>(clamp(xs, vec4<f32>(0.0), vec4<f32>(f32(params.wf - 1u))));
        let yi = vec4<u32>(clamp(ys, vec4<f32>(0.0), vec4<f32>(f32(params.hf - 1u))));
        tap_idx[t] = yi * params.wf + xi;
    }
    fov[v] = select(0u, 1u, valid[0]);
    let plane = params.hf * params.wf;
    for (var c = 0u; c < params.c; c++) {
        var acc = 0.0;
        for (var t = 0u; t < params.t; t++) {
            if (!valid[t]) { continue; }
            let base = (t * params.c + c) * plane;
            let ti = tap_idx[t];
            let tw = tap_w[t];
            var s = 0.0;
            s += feat(base + ti.x) * tw.x;
            s += feat(base + ti.y) * tw.y;
            s += feat(base + ti.z) * tw.z;
            s += feat(base + ti.w) * tw.w;
            acc += s;
        }
        var out = 0.0;
        if (count > 0u) { out = acc / f32(count); }
        lifted[c * nv + v] = LT(out);
    }
}
