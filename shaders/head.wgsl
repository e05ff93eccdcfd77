// Voxel head + Gaussian splatting + argmax (SPEC §4.5); see src/ops/head.rs. After
// head_bin.wgsl has listed each tile's Gaussians and tabled their parameters, one
// thread per output voxel: trilinear sample of F_fused for every channel, LayerNorm,
// linear -> V_voxel; the tile's Gaussians -> V_gauss; label = first maximum of
// V_voxel + V_gauss.
//
// Loads are what this kernel waits on (on llvmpipe every storage load is a loop over
// the SIMD lanes): the LayerNorm and linear parameters come from a uniform array, the
// Gaussian table and F_exp are read as vec4s.
#include "common.wgsl"
#dtype FT 1
#include "head_params.wgsl"
#include "trilinear.wgsl"

const MAX_C: u32 = 256u;
const MAX_N: u32 = 32u;

// Channels, classes, SH coefficients per class and SH degree as pipeline constants, so
// the per-voxel loops have fixed trip counts and the compiler can keep h[], g[] and
// y[] in registers.
override CH: u32 = 16u;
override NC: u32 = 20u;
override JN: u32 = 4u;
override DEG: u32 = 1u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> feats: array<FT>;    // F_fused [C, X, Y, Z]
@group(0) @binding(2) var<storage, read> bins: array<u32>;    // table [K, 16], lists
@group(0) @binding(3) var<storage, read> table: array<vec4<f32>>;  // the same buffer
@group(0) @binding(4) var<storage, read> f_exp: array<f32>;  // [K, N * J]
@group(0) @binding(9) var<storage, read> f_exp4: array<vec4<f32>>;  // the same, J % 4 == 0
// lin_w [N, C], then norm_w [C], norm_b [C], lin_b [N].
@group(0) @binding(5) var<uniform> hw: array<vec4<f32>, 4096>;
@group(0) @binding(6) var<storage, read_write> labels: array<u32>;
@group(0) @binding(7) var<storage, read_write> v_voxel: array<f32>;
@group(0) @binding(8) var<storage, read_write> v_gauss: array<f32>;

fn hw_at(i: u32) -> f32 { return hw[i >> 2u][i & 3u]; }
fn lin_w(i: u32) -> f32 { return hw_at(i); }
fn norm_w(c: u32) -> f32 { return hw_at(NC * CH + c); }
fn norm_b(c: u32) -> f32 { return hw_at(NC * CH + CH + c); }
fn lin_b(n: u32) -> f32 { return hw_at(NC * CH + 2u * CH + n); }

fn sh(d: vec3<f32>, degree: u32, out: ptr<function, array<f32, 16>>) {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    (*out)[0] = 0.28209479177387814;
    if (degree >= 1u) {
        (*out)[1] = -0.4886025119029199 * y;
        (*out)[2] = 0.4886025119029199 * z;
        (*out)[3] = -0.4886025119029199 * x;
    }
    if (degree >= 2u) {
        let xx = x * x; let yy = y * y; let zz = z * z;
        let xy = x * y; let yz = y * z; let xz = x * z;
        (*out)[4] = 1.0925484305920792 * xy;
        (*out)[5] = -1.0925484305920792 * yz;
        (*out)[6] = 0.31539156525252005 * (2.0 * zz - xx - yy);
        (*out)[7] = -1.0925484305920792 * xz;
        (*out)[8] = 0.5462742152960396 * (xx - yy);
        if (degree >= 3u) {
            (*out)[9] = -0.5900435899266435 * y * (3.0 * xx - yy);
            (*out)[10] = 2.890611442640554 * xy * z;
            (*out)[11] = -0.4570457994644658 * y * (4.0 * zz - xx - yy);
            (*out)[12] = 0.3731763325901154 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            (*out)[13] = -0.4570457994644658 * x * (4.0 * zz - xx - yy);
            (*out)[14] = 1.445305721320277 * z * (xx - yy);
            (*out)[15] = -0.5900435899266435 * x * (xx - 3.0 * yy);
        }
    }
}

fn at(c: u32, i: u32, j: u32, k: u32) -> f32 {
    return f32(feats[((c * params.x + i) * params.y + j) * params.z + k]);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let idx = thread_id(th);
    let xo = params.x * params.u;
    let yo = params.y * params.u;
    let zo = params.z * params.u;
    let nv = xo * yo * zo;
    if (idx >= nv) { return; }
    let a = idx / (yo * zo);
    let b = (idx / zo) % yo;
    let d = idx % zo;

    // Upsampled features of this voxel only, then LayerNorm.
    let ax = trilinear_axis(a, params.x, params.u);
    let ay = trilinear_axis(b, params.y, params.u);
    let az = trilinear_axis(d, params.z, params.u);
    var h: array<f32, MAX_C>;
    var sum = 0.0;
    for (var c = 0u; c < CH; c++) {
        let v00 = mix(at(c, ax.i0, ay.i0, az.i0), at(c, ax.i0, ay.i0, az.i1), az.l);
        let v01 = mix(at(c, ax.i0, ay.i1, az.i0), at(c, ax.i0, ay.i1, az.i1), az.l);
        let v10 = mix(at(c, ax.i1, ay.i0, az.i0), at(c, ax.i1, ay.i0, az.i1), az.l);
        let v11 = mix(at(c, ax.i1, ay.i1, az.i0), at(c, ax.i1, ay.i1, az.i1), az.l);
        h[c] = mix(mix(v00, v01, ay.l), mix(v10, v11, ay.l), ax.l);
        sum += h[c];
    }
    let mean = sum / f32(CH);
    var sq = 0.0;
    for (var c = 0u; c < CH; c++) {
        let e = h[c] - mean;
        sq += e * e;
    }
    let inv = 1.0 / sqrt(sq / f32(CH) + params.eps);
    for (var c = 0u; c < CH; c++) {
        h[c] = (h[c] - mean) * inv * norm_w(c) + norm_b(c);
    }

    // Gaussians of this voxel's tile, in anchor order.
    var g: array<f32, MAX_N>;
    for (var n = 0u; n < NC; n++) { g[n] = 0.0; }
    if (params.with_gaussians != 0u) {
        let u = f32(params.u);
        let centre = (vec3<f32>(f32(a), f32(b), f32(d)) + 0.5) / u;
        let tile = ((a / TILE) * params.ty + b / TILE) * params.tz + d / TILE;
        let base = params.k * 16u + tile * (params.k + 1u);
        let count = bins[base];
        var y: array<f32, 16>;
        for (var t = 0u; t < count; t++) {
            let i = bins[base + 1u + t];
            let p0 = table[i * 4u];
            let p1 = table[i * 4u + 1u];
            let m = p0.xyz;
            let s = vec3<f32>(p0.w, p1.xy);
            let dd = centre - m;
            let r = 3.0 * max(max(s.x, s.y), s.z);
            if (any(abs(dd) > vec3<f32>(r))) { continue; }
            let p2 = table[i * 4u + 2u];
            let p3 = table[i * 4u + 3u];
            let r0 = vec3<f32>(p1.w, p2.xy);
            let r1 = vec3<f32>(p2.zw, p3.x);
            let r2 = p3.yzw;
            let t0 = (dd.x * r0.x + dd.y * r0.y + dd.z * r0.z) / s.x;
            let t1 = (dd.x * r1.x + dd.y * r1.y + dd.z * r1.z) / s.y;
            let t2 = (dd.x * r2.x + dd.y * r2.y + dd.z * r2.z) / s.z;
            let q = t0 * t0 + t1 * t1 + t2 * t2;
            let norm = max(sqrt(dd.x * dd.x + dd.y * dd.y + dd.z * dd.z), 1e-6);
            sh(dd / norm, DEG, &y);
            let weight = p1.z * exp(-0.5 * q);
            let e = i * NC * JN;
            for (var n = 0u; n < NC; n++) {
                var v = 0.0;
                if (JN % 4u == 0u) {
                    for (var j = 0u; j < JN; j += 4u) {
                        let f = f_exp4[(e + n * JN + j) / 4u];
                        v += y[j] * f.x;
                        v += y[j + 1u] * f.y;
                        v += y[j + 2u] * f.z;
                        v += y[j + 3u] * f.w;
                    }
                } else {
                    for (var j = 0u; j < JN; j++) { v += y[j] * f_exp[e + n * JN + j]; }
                }
                g[n] += weight * v;
            }
        }
    }

    var best = 0u;
    var best_v = 0.0;
    for (var n = 0u; n < NC; n++) {
        var s = 0.0;
        if (CH % 4u == 0u) {
            // Four weights per uniform vec4 (lin_w starts the array, rows of CH floats),
            // added in channel order as below.
            for (var c = 0u; c < CH; c += 4u) {
                let w = hw[(n * CH + c) / 4u];
                s += w.x * h[c];
                s += w.y * h[c + 1u];
                s += w.z * h[c + 2u];
                s += w.w * h[c + 3u];
            }
        } else {
            for (var c = 0u; c < CH; c++) { s += lin_w(n * CH + c) * h[c]; }
        }
        let logit = s + lin_b(n);
        if (params.keep_logits != 0u) {
            v_voxel[n * nv + idx] = logit;
            v_gauss[n * nv + idx] = g[n];
        }
        let total = logit + g[n];
        if (n == 0u || total > best_v) {
            best = n;
            best_v = total;
        }
    }
    labels[idx] = best;
}
