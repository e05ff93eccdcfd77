// Voxel head + Gaussian splatting + argmax (SPEC §4.5); see src/ops/head.rs.
// `bin`: one thread per 8^3 tile lists, in anchor order, the Gaussians whose 3-sigma
// box may reach the tile. `main`: one thread per output voxel: trilinear sample of
// F_fused for every channel, LayerNorm, linear -> V_voxel; the tile's Gaussians ->
// V_gauss; label = first maximum of V_voxel + V_gauss.
#include "common.wgsl"
#include "trilinear.wgsl"

struct Params {
    c: u32, x: u32, y: u32, z: u32,
    u: u32, n: u32, degree: u32, k: u32,
    tx: u32, ty: u32, tz: u32,
    eps: f32, with_gaussians: u32, keep_logits: u32,
}

const TILE: u32 = 8u;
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
@group(0) @binding(1) var<storage, read> feats: array<f32>;   // F_fused [C, X, Y, Z]
@group(0) @binding(2) var<storage, read> gauss: array<f32>;   // [K, 11]
@group(0) @binding(3) var<storage, read> f_exp: array<f32>;   // [K, N * J]
@group(0) @binding(4) var<storage, read> norm_w: array<f32>;
@group(0) @binding(5) var<storage, read> norm_b: array<f32>;
@group(0) @binding(6) var<storage, read> lin_w: array<f32>;   // [N, C]
@group(0) @binding(7) var<storage, read> lin_b: array<f32>;
@group(0) @binding(8) var<storage, read_write> labels: array<u32>;
@group(0) @binding(9) var<storage, read_write> bins: array<u32>;  // [tiles, K + 1]
@group(0) @binding(10) var<storage, read_write> v_voxel: array<f32>;
@group(0) @binding(11) var<storage, read_write> v_gauss: array<f32>;

fn radius(i: u32) -> f32 {
    let b = i * 11u;
    return 3.0 * max(max(gauss[b + 3u], gauss[b + 4u]), gauss[b + 5u]);
}

@compute @workgroup_size(WG)
fn bin(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid);
    if (t >= params.tx * params.ty * params.tz) { return; }
    let tile = vec3<i32>(vec3<u32>(t / (params.ty * params.tz), (t / params.tz) % params.ty, t % params.tz));
    let lo_t = tile * i32(TILE);
    let hi_t = lo_t + i32(TILE - 1u);
    let u = f32(params.u);
    var count = 0u;
    let base = t * (params.k + 1u);
    for (var i = 0u; i < params.k; i++) {
        let m = vec3<f32>(gauss[i * 11u], gauss[i * 11u + 1u], gauss[i * 11u + 2u]);
        let r = radius(i);
        // Output indices a whose centre (a + 0.5) / u may lie within r of m, widened by
        // one voxel each side (a superset; the exact test runs per voxel).
        let lo = vec3<i32>(floor(u * (m - r) - 0.5)) - 1;
        let hi = vec3<i32>(ceil(u * (m + r) - 0.5)) + 1;
        if (all(lo <= hi_t) && all(hi >= lo_t)) {
            bins[base + 1u + count] = i;
            count += 1u;
        }
    }
    bins[base] = count;
}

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
    return feats[((c * params.x + i) * params.y + j) * params.z + k];
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let idx = thread_index(wid, nwg, lid);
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
        h[c] = (h[c] - mean) * inv * norm_w[c] + norm_b[c];
    }

    // Gaussians of this voxel's tile, in anchor order.
    var g: array<f32, MAX_N>;
    for (var n = 0u; n < NC; n++) { g[n] = 0.0; }
    if (params.with_gaussians != 0u) {
        let u = f32(params.u);
        let centre = (vec3<f32>(f32(a), f32(b), f32(d)) + 0.5) / u;
        let tile = ((a / TILE) * params.ty + b / TILE) * params.tz + d / TILE;
        let base = tile * (params.k + 1u);
        let count = bins[base];
        var y: array<f32, 16>;
        for (var t = 0u; t < count; t++) {
            let i = bins[base + 1u + t];
            let p = i * 11u;
            let m = vec3<f32>(gauss[p], gauss[p + 1u], gauss[p + 2u]);
            let s = vec3<f32>(gauss[p + 3u], gauss[p + 4u], gauss[p + 5u]);
            let dd = centre - m;
            let r = 3.0 * max(max(s.x, s.y), s.z);
            if (any(abs(dd) > vec3<f32>(r))) { continue; }
            let qw = gauss[p + 6u]; let qx = gauss[p + 7u]; let qy = gauss[p + 8u]; let qz = gauss[p + 9u];
            // Columns of R (3DGS build_rotation): (R^T d)_k = sum_l d_l R[l][k].
            let r0 = vec3<f32>(1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy));
            let r1 = vec3<f32>(2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx));
            let r2 = vec3<f32>(2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy));
            let t0 = (dd.x * r0.x + dd.y * r0.y + dd.z * r0.z) / s.x;
            let t1 = (dd.x * r1.x + dd.y * r1.y + dd.z * r1.z) / s.y;
            let t2 = (dd.x * r2.x + dd.y * r2.y + dd.z * r2.z) / s.z;
            let q = t0 * t0 + t1 * t1 + t2 * t2;
            let norm = max(sqrt(dd.x * dd.x + dd.y * dd.y + dd.z * dd.z), 1e-6);
            sh(dd / norm, DEG, &y);
            let weight = gauss[p + 10u] * exp(-0.5 * q);
            let e = i * NC * JN;
            for (var n = 0u; n < NC; n++) {
                var v = 0.0;
                for (var j = 0u; j < JN; j++) { v += y[j] * f_exp[e + n * JN + j]; }
                g[n] += weight * v;
            }
        }
    }

    var best = 0u;
    var best_v = 0.0;
    for (var n = 0u; n < NC; n++) {
        var s = 0.0;
        for (var c = 0u; c < CH; c++) { s += lin_w[n * CH + c] * h[c]; }
        let logit = s + lin_b[n];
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
