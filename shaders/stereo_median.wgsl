// 3x3 median of the valid (>= 0) disparities around each valid pixel; invalid pixels
// stay -1. The lower middle of an even count, as ops::stereo::reference::median3.
#include "common.wgsl"

struct Params { w: u32, h: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> disp: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    if (i >= params.w * params.h) { return; }
    if (disp[i] < 0.0) { out[i] = -1.0; return; }
    let x = i32(i % params.w);
    let y = i32(i / params.w);
    var v: array<f32, 9>;
    var n = 0u;
    for (var yy = max(y - 1, 0); yy < min(y + 2, i32(params.h)); yy++) {
        for (var xx = max(x - 1, 0); xx < min(x + 2, i32(params.w)); xx++) {
            let e = disp[u32(yy) * params.w + u32(xx)];
            if (e >= 0.0) {
                // Insertion into the sorted prefix.
                var j = n;
                while (j > 0u && v[j - 1u] > e) { v[j] = v[j - 1u]; j--; }
                v[j] = e;
                n++;
            }
        }
    }
    out[i] = v[(n - 1u) / 2u];
}
