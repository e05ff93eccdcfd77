// Trilinear upsampling of [C, X, Y, Z] by an integer factor u, align_corners=False
// (PyTorch): source (dst + 0.5) / u - 0.5 clamped at 0, neighbours clamped at n - 1.
// With `residual`, the output adds a tensor of its own shape: y = up(x) + r.
#include "common.wgsl"
#dtype XT 1
#dtype YT 2
#dtype RT 3
#include "trilinear.wgsl"

struct Params { c: u32, x: u32, y: u32, z: u32, u: u32, residual: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<XT>;
@group(0) @binding(2) var<storage, read_write> dst: array<YT>;
@group(0) @binding(3) var<storage, read> res: array<RT>;

fn at(c: u32, i: u32, j: u32, k: u32) -> f32 {
    return f32(src[((c * params.x + i) * params.y + j) * params.z + k]);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let i = thread_id(th);
    let ox = params.x * params.u;
    let oy = params.y * params.u;
    let oz = params.z * params.u;
    if (i >= params.c * ox * oy * oz) { return; }
    let d = i % oz;
    let b = (i / oz) % oy;
    let a = (i / (oz * oy)) % ox;
    let c = i / (oz * oy * ox);
    let ax = trilinear_axis(a, params.x, params.u);
    let ay = trilinear_axis(b, params.y, params.u);
    let az = trilinear_axis(d, params.z, params.u);
    let v00 = mix(at(c, ax.i0, ay.i0, az.i0), at(c, ax.i0, ay.i0, az.i1), az.l);
    let v01 = mix(at(c, ax.i0, ay.i1, az.i0), at(c, ax.i0, ay.i1, az.i1), az.l);
    let v10 = mix(at(c, ax.i1, ay.i0, az.i0), at(c, ax.i1, ay.i0, az.i1), az.l);
    let v11 = mix(at(c, ax.i1, ay.i1, az.i0), at(c, ax.i1, ay.i1, az.i1), az.l);
    var v = mix(mix(v00, v01, ay.l), mix(v10, v11, ay.l), ax.l);
    if (params.residual != 0u) { v += f32(res[i]); }
    dst[i] = YT(v);
}
