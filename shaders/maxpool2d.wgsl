// 2D max pooling of [C, H, W]; padding counts as -inf (PyTorch MaxPool2d).
#include "common.wgsl"
#dtype XT 1
#dtype YT 2

struct Params { c: u32, h: u32, w: u32, oh: u32, ow: u32, k: u32, s: u32, p: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<XT>;
@group(0) @binding(2) var<storage, read_write> y: array<YT>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.c * params.oh * params.ow) { return; }
    let ox = i % params.ow;
    let oy = (i / params.ow) % params.oh;
    let c = i / (params.ow * params.oh);
    var m = -3.4028234663852886e38;
    var any = false;
    for (var ky = 0u; ky < params.k; ky++) {
        let iy = i32(oy * params.s + ky) - i32(params.p);
        if (iy < 0 || iy >= i32(params.h)) { continue; }
        for (var kx = 0u; kx < params.k; kx++) {
            let ix = i32(ox * params.s + kx) - i32(params.p);
            if (ix < 0 || ix >= i32(params.w)) { continue; }
            let v = f32(x[(c * params.h + u32(iy)) * params.w + u32(ix)]);
            if (!any || v > m) { m = v; any = true; }
        }
    }
    y[i] = YT(m);
}
