// Voxel head + Gaussian splatting + argmax (SPEC §4.5); see src/ops/head.rs. After
// head_bin.wgsl has listed each tile's Gaussians and tabled their parameters, one
// thread per block of up to 2 x 2 x 2 output voxels (Blocks in head.rs): trilinear
// sample of F_fused for every channel, LayerNorm, linear -> V_voxel; the tile's
// Gaussians -> V_gauss; label = first maximum of V_voxel + V_gauss. Every voxel's
// sums are those of one voxel alone, in the same order.
//
// Loads are what this kernel waits on (on llvmpipe every storage load is a loop over
// the SIMD lanes): a block's voxels share each trilinear tap and each Gaussian's
// parameters (one load serves them all), the LayerNorm and linear parameters come
// from a uniform array, the Gaussian table and F_exp are read as vec4s.
#include "common.wgsl"
#dtype FT 1
#include "head_params.wgsl"
#include "trilinear.wgsl"

// Voxels a thread computes (a block of up to 2 x 2 x 2) and the register arrays they
// need; the host keeps CH * NV, NC * NV and JN * NV within MAX_HV, MAX_VN, MAX_VJ.
// Larger arrays would cost compile time: llvmpipe's grows with their square. The
// loops over h[] stay short enough for Mesa to unroll them (at most 32 iterations
// and 800 instructions in all), so that h[] lives in registers, not in per-lane
// memory: hence at most 128 channel values, and LayerNorm four channels a step.
const MAX_V: u32 = 8u;
const MAX_HV: u32 = 128u;
const MAX_VN: u32 = 160u;
const MAX_VJ: u32 = 32u;

// Channels, classes, SH coefficients per class and SH degree as pipeline constants, so
// the per-voxel loops have fixed trip counts and the compiler can keep h[], g[] and
// y[] in registers.
override CH: u32 = 16u;
override NC: u32 = 20u;
override JN: u32 = 4u;
override DEG: u32 = 1u;
// The block of output voxels a thread computes: 1 or 2 along each axis.
override BX: u32 = 1u;
override BY: u32 = 1u;
override BZ: u32 = 1u;
override NV: u32 = BX * BY * BZ;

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
// With TEX: the launch's x-slab of F_fused, [C, sx, Y, Z] from x-slice fx0, staged by
// stage_rows.wgsl in the executor's scratch texture (4 floats a texel). llvmpipe
// fetches a texel with one vector gather where a storage load loops over the lanes.
@group(0) @binding(10) var feats_t: texture_2d<f32>;
override TEX: bool = false;
// With TEX4 (channels a multiple of 4) the slab is staged four channels a texel
// (stage_rows.wgsl `channels`): texel (voxel l of the slab) * CH / 4 + c4 holds
// channels 4 c4 .. 4 c4 + 3, so one fetch serves four channels of a tap.
override TEX4: bool = false;
// With FTEX (TEX4 and J % 4 == 0) F_exp is staged in the same texture from texel
// params.goff on, four coefficients a texel.
override FTEX: bool = false;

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

// TEX4: channels 4 c4 .. 4 c4 + 3 at (i, j, k).
fn at4(c4: u32, i: u32, j: u32, k: u32) -> vec4<f32> {
    let l = ((i - params.fx0) * params.y + j) * params.z + k;
    return textureLoad(feats_t, scratch_at(l * (CH / 4u) + c4), 0);
}

fn at(c: u32, i: u32, j: u32, k: u32) -> f32 {
    if (TEX) {
        let l = ((c * params.sx + i - params.fx0) * params.y + j) * params.z + k;
        return textureLoad(feats_t, scratch_at(l >> 2u), 0)[l & 3u];
    }
    return f32(feats[((c * params.x + i) * params.y + j) * params.z + k]);
}

// One axis of a block: the output index of each of its (up to two) voxels, clamped
// into the grid (a voxel outside it is computed and not written), and whether each
// lies inside. `b` is the block's index along the axis, `o` the grid's offset.
struct BlockAxis { d0: u32, d1: u32, in0: bool, in1: bool }

fn block_axis(b: u32, bn: u32, o: u32, n: u32) -> BlockAxis {
    let first = i32(b * bn) - i32(o);
    let second = first + i32(bn) - 1;
    let last = i32(n) - 1;
    return BlockAxis(u32(clamp(first, 0, last)), u32(clamp(second, 0, last)),
        first >= 0 && first <= last, bn == 2u && second >= 0 && second <= last);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let t_id = thread_id(th);
    if (t_id >= params.nbx * params.by * params.bz) { return; }
    let xo = params.x * params.u;
    let yo = params.y * params.u;
    let zo = params.z * params.u;
    let nv = xo * yo * zo;
    let bxi = params.bx0 + t_id / (params.by * params.bz);
    let byi = (t_id / params.bz) % params.by;
    let bzi = t_id % params.bz;
    let ex = block_axis(bxi, BX, params.o, xo);
    let ey = block_axis(byi, BY, params.o, yo);
    let ez = block_axis(bzi, BZ, params.o, zo);

    // The voxels of a block read the same taps (the host pairs voxels so that they
    // do); each has its own weights.
    let ax0 = trilinear_axis(ex.d0, params.x, params.u);
    let ay0 = trilinear_axis(ey.d0, params.y, params.u);
    let az0 = trilinear_axis(ez.d0, params.z, params.u);

    // Block voxel v = (vx * BY + vy) * BZ + vz: its coordinates, its output index,
    // whether it lies in the grid, and its trilinear weights.
    var pos: array<vec3<u32>, MAX_V>;
    var out_idx: array<u32, MAX_V>;
    var valid: array<bool, MAX_V>;
    var lw: array<vec3<f32>, MAX_V>;
    {
        var pa = array<u32, 2>(ex.d0, ex.d1);
        var pb = array<u32, 2>(ey.d0, ey.d1);
        var pd = array<u32, 2>(ez.d0, ez.d1);
        var ia = array<bool, 2>(ex.in0, ex.in1);
        var ib = array<bool, 2>(ey.in0, ey.in1);
        var id = array<bool, 2>(ez.in0, ez.in1);
        var lx = array<f32, 2>(ax0.l, trilinear_axis(ex.d1, params.x, params.u).l);
        var ly = array<f32, 2>(ay0.l, trilinear_axis(ey.d1, params.y, params.u).l);
        var lz = array<f32, 2>(az0.l, trilinear_axis(ez.d1, params.z, params.u).l);
        for (var v = 0u; v < NV; v++) {
            let vx = v / (BY * BZ);
            let vy = (v / BZ) % BY;
            let vz = v % BZ;
            pos[v] = vec3<u32>(pa[vx], pb[vy], pd[vz]);
            out_idx[v] = (pa[vx] * yo + pb[vy]) * zo + pd[vz];
            valid[v] = ia[vx] && ib[vy] && id[vz];
            lw[v] = vec3<f32>(lx[vx], ly[vy], lz[vz]);
        }
    }

    // Upsampled features of the block's voxels only (one load of each tap per
    // channel), then LayerNorm per voxel.
    var h: array<f32, MAX_HV>;
    var sum: array<f32, MAX_V>;
    for (var v = 0u; v < NV; v++) { sum[v] = 0.0; }
    // TEX4: four channels a fetch, each channel's sample and sum as below.
    for (var c4 = 0u; c4 < select(0u, CH / 4u, TEX4); c4++) {
        let t000 = at4(c4, ax0.i0, ay0.i0, az0.i0);
        let t001 = at4(c4, ax0.i0, ay0.i0, az0.i1);
        let t010 = at4(c4, ax0.i0, ay0.i1, az0.i0);
        let t011 = at4(c4, ax0.i0, ay0.i1, az0.i1);
        let t100 = at4(c4, ax0.i1, ay0.i0, az0.i0);
        let t101 = at4(c4, ax0.i1, ay0.i0, az0.i1);
        let t110 = at4(c4, ax0.i1, ay0.i1, az0.i0);
        let t111 = at4(c4, ax0.i1, ay0.i1, az0.i1);
        for (var v = 0u; v < NV; v++) {
            let l = lw[v];
            let v00 = mix(t000, t001, l.z);
            let v01 = mix(t010, t011, l.z);
            let v10 = mix(t100, t101, l.z);
            let v11 = mix(t110, t111, l.z);
            let hv = mix(mix(v00, v01, l.y), mix(v10, v11, l.y), l.x);
            let c = v * CH + c4 * 4u;
            h[c] = hv.x;
            h[c + 1u] = hv.y;
            h[c + 2u] = hv.z;
            h[c + 3u] = hv.w;
            sum[v] += hv.x;
            sum[v] += hv.y;
            sum[v] += hv.z;
            sum[v] += hv.w;
        }
    }
    for (var c = 0u; c < select(CH, 0u, TEX4); c++) {
        let t000 = at(c, ax0.i0, ay0.i0, az0.i0);
        let t001 = at(c, ax0.i0, ay0.i0, az0.i1);
        let t010 = at(c, ax0.i0, ay0.i1, az0.i0);
        let t011 = at(c, ax0.i0, ay0.i1, az0.i1);
        let t100 = at(c, ax0.i1, ay0.i0, az0.i0);
        let t101 = at(c, ax0.i1, ay0.i0, az0.i1);
        let t110 = at(c, ax0.i1, ay0.i1, az0.i0);
        let t111 = at(c, ax0.i1, ay0.i1, az0.i1);
        for (var v = 0u; v < NV; v++) {
            let l = lw[v];
            let v00 = mix(t000, t001, l.z);
            let v01 = mix(t010, t011, l.z);
            let v10 = mix(t100, t101, l.z);
            let v11 = mix(t110, t111, l.z);
            let hv = mix(mix(v00, v01, l.y), mix(v10, v11, l.y), l.x);
            h[v * CH + c] = hv;
            sum[v] += hv;
        }
    }
    var mean: array<f32, MAX_V>;
    var inv: array<f32, MAX_V>;
    for (var v = 0u; v < NV; v++) {
        mean[v] = sum[v] / f32(CH);
        var sq = 0.0;
        if (CH % 4u == 0u) {
            // Four channels an iteration, in channel order as below: a loop of at
            // most 32 iterations, which Mesa unrolls.
            for (var c = 0u; c < CH; c += 4u) {
                let e0 = h[v * CH + c] - mean[v];
                sq += e0 * e0;
                let e1 = h[v * CH + c + 1u] - mean[v];
                sq += e1 * e1;
                let e2 = h[v * CH + c + 2u] - mean[v];
                sq += e2 * e2;
                let e3 = h[v * CH + c + 3u] - mean[v];
                sq += e3 * e3;
            }
        } else {
            for (var c = 0u; c < CH; c++) {
                let e = h[v * CH + c] - mean[v];
                sq += e * e;
            }
        }
        inv[v] = 1.0 / sqrt(sq / f32(CH) + params.eps);
    }
    if (CH % 4u == 0u) {
        for (var c = 0u; c < CH; c += 4u) {
            let nw = hw[(NC * CH + c) / 4u];
            let nb = hw[(NC * CH + CH + c) / 4u];
            for (var v = 0u; v < NV; v++) {
                let i = v * CH + c;
                h[i] = (h[i] - mean[v]) * inv[v] * nw.x + nb.x;
                h[i + 1u] = (h[i + 1u] - mean[v]) * inv[v] * nw.y + nb.y;
                h[i + 2u] = (h[i + 2u] - mean[v]) * inv[v] * nw.z + nb.z;
                h[i + 3u] = (h[i + 3u] - mean[v]) * inv[v] * nw.w + nb.w;
            }
        }
    } else {
        for (var c = 0u; c < CH; c++) {
            let nw = norm_w(c);
            let nb = norm_b(c);
            for (var v = 0u; v < NV; v++) {
                h[v * CH + c] = (h[v * CH + c] - mean[v]) * inv[v] * nw + nb;
            }
        }
    }

    // Gaussians of the block's tile, in anchor order; each voxel adds those whose
    // 3-sigma cube holds its centre.
    var g: array<f32, MAX_VN>;
    for (var q = 0u; q < NV * NC; q++) { g[q] = 0.0; }
    if (params.with_gaussians != 0u) {
        let u = f32(params.u);
        var centre: array<vec3<f32>, MAX_V>;
        for (var v = 0u; v < NV; v++) {
            centre[v] = (vec3<f32>(pos[v]) + 0.5) / u;
        }
        let tile = (((bxi * BX) / TILE) * params.ty + (byi * BY) / TILE) * params.tz
            + (bzi * BZ) / TILE;
        let base = params.k * 16u + tile * (params.k + 1u);
        let count = bins[base];
        var y: array<f32, MAX_VJ>;
        var weight: array<f32, MAX_V>;
        var inside: array<bool, MAX_V>;
        var g_part: array<f32, MAX_V>;
        for (var t = 0u; t < count; t++) {
            let i = bins[base + 1u + t];
            let p0 = table[i * 4u];
            let p1 = table[i * 4u + 1u];
            let m = p0.xyz;
            let s = vec3<f32>(p0.w, p1.xy);
            let r = 3.0 * max(max(s.x, s.y), s.z);
            var any_inside = false;
            for (var v = 0u; v < NV; v++) {
                inside[v] = !any(abs(centre[v] - m) > vec3<f32>(r));
                any_inside = any_inside || inside[v];
            }
            if (!any_inside) { continue; }
            let p2 = table[i * 4u + 2u];
            let p3 = table[i * 4u + 3u];
            let r0 = vec3<f32>(p1.w, p2.xy);
            let r1 = vec3<f32>(p2.zw, p3.x);
            let r2 = p3.yzw;
            for (var v = 0u; v < NV; v++) {
                let dd = centre[v] - m;
                let t0 = (dd.x * r0.x + dd.y * r0.y + dd.z * r0.z) / s.x;
                let t1 = (dd.x * r1.x + dd.y * r1.y + dd.z * r1.z) / s.y;
                let t2 = (dd.x * r2.x + dd.y * r2.y + dd.z * r2.z) / s.z;
                let q = t0 * t0 + t1 * t1 + t2 * t2;
                let norm = max(sqrt(dd.x * dd.x + dd.y * dd.y + dd.z * dd.z), 1e-6);
                var yv: array<f32, 16>;
                sh(dd / norm, DEG, &yv);
                for (var j = 0u; j < JN; j++) { y[v * JN + j] = yv[j]; }
                weight[v] = p1.z * exp(-0.5 * q);
            }
            let e = i * NC * JN;
            for (var n = 0u; n < NC; n++) {
                for (var j4 = 0u; j4 < JN; j4 += 4u) {
                    // F_exp four coefficients a load where J % 4 == 0, else one.
                    var f = vec4<f32>(0.0);
                    if (FTEX) {
                        let t = params.goff + (e + n * JN + j4) / 4u;
                        f = textureLoad(feats_t, scratch_at(t), 0);
                    } else if (JN % 4u == 0u) {
                        f = f_exp4[(e + n * JN + j4) / 4u];
                    } else {
                        for (var q = 0u; q < min(4u, JN - j4); q++) {
                            f[q] = f_exp[e + n * JN + j4 + q];
                        }
                    }
                    for (var v = 0u; v < NV; v++) {
                        // The partial sum of class n over coefficients j4.. (below).
                        var acc = select(0.0, g_part[v], j4 > 0u);
                        for (var q = 0u; q < min(4u, JN - j4); q++) {
                            acc += y[v * JN + j4 + q] * f[q];
                        }
                        g_part[v] = acc;
                    }
                }
                for (var v = 0u; v < NV; v++) {
                    if (inside[v]) { g[v * NC + n] += weight[v] * g_part[v]; }
                }
            }
        }
    }

    var best: array<u32, MAX_V>;
    var best_v: array<f32, MAX_V>;
    var acc: array<f32, MAX_V>;
    for (var n = 0u; n < NC; n++) {
        for (var v = 0u; v < NV; v++) { acc[v] = 0.0; }
        if (CH % 4u == 0u) {
            // Four weights per uniform vec4 (lin_w starts the array, rows of CH floats),
            // added in channel order as below.
            for (var c = 0u; c < CH; c += 4u) {
                let w = hw[(n * CH + c) / 4u];
                for (var v = 0u; v < NV; v++) {
                    var s = acc[v];
                    s += w.x * h[v * CH + c];
                    s += w.y * h[v * CH + c + 1u];
                    s += w.z * h[v * CH + c + 2u];
                    s += w.w * h[v * CH + c + 3u];
                    acc[v] = s;
                }
            }
        } else {
            for (var c = 0u; c < CH; c++) {
                let w = lin_w(n * CH + c);
                for (var v = 0u; v < NV; v++) { acc[v] += w * h[v * CH + c]; }
            }
        }
        for (var v = 0u; v < NV; v++) {
            let logit = acc[v] + lin_b(n);
            if (params.keep_logits != 0u && valid[v]) {
                v_voxel[n * nv + out_idx[v]] = logit;
                v_gauss[n * nv + out_idx[v]] = g[v * NC + n];
            }
            let total = logit + g[v * NC + n];
            if (n == 0u || total > best_v[v]) {
                best[v] = n;
                best_v[v] = total;
            }
        }
    }
    for (var v = 0u; v < NV; v++) {
        if (valid[v]) { labels[out_idx[v]] = best[v]; }
    }
}
