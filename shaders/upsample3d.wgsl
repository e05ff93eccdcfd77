// Trilinear upsampling of [C, X, Y, Z] by an integer factor u, align_corners=False
// (PyTorch): source (dst + 0.5) / u - 0.5 clamped at 0, neighbours clamped at n - 1.
#include "common.wgsl"

struct Params { c: u32, x: u32, y: u32, z: u32, u: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

struct Axis { i0: u32, i1: u32, l: f32 }

fn axis(d: u32, n: u32) -> Axis {
    let s = max((f32(d) + 0.5) / f32(params.u) - 0.5, 0.0);
    let i0 = min(u32(floor(s)), n - 1u);
    return Axis(i0, min(i0 + 1u, n - 1u), s - f32(i0));
}

fn at(c: u32, i: u32, j: u32, k: u32) -> f32 {
    return src[((c * params.x + i) * params.y + j) * params.z + k];
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid);
    let ox = params.x * params.u;
    let oy = params.y * params.u;
    let oz = params.z * params.u;
    if (i >= params.c * ox * oy * oz) { return; }
    let d = i % oz;
    let b = (i / oz) % oy;
    let a = (i / (oz * oy)) % ox;
    let c = i / (oz * oy * ox);
    let ax = axis(a, params.x);
    let ay = axis(b, params.y);
    let az = axis(d, params.z);
    let v00 = mix(at(c, ax.i0, ay.i0, az.i0), at(c, ax.i0, ay.i0, az.i1), az.l);
    let v01 = mix(at(c, ax.i0, ay.i1, az.i0), at(c, ax.i0, ay.i1, az.i1), az.l);
    let v10 = mix(at(c, ax.i1, ay.i0, az.i0), at(c, ax.i1, ay.i0, az.i1), az.l);
    let v11 = mix(at(c, ax.i1, ay.i1, az.i0), at(c, ax.i1, ay.i1, az.i1), az.l);
    dst[i] = mix(mix(v00, v01, ay.l), mix(v10, v11, ay.l), ax.l);
}
