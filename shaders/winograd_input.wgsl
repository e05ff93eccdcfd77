// Winograd input transform (src/ops/conv/winograd_gpu.rs): one thread per (input
// channel, 4 consecutive tiles) of a block of tiles, V[ξ, ic, t] = (Bᵀ_z ⊗ Bᵀ_y ⊗ Bᵀ_x) d
// for each tile's AZ x AY x AX input patch d (zero outside the input: the padding),
// the 4 tiles as the components of vec4s. Tiles `nb..nb4` of the block (its round-up
// to 4) get zeros.
#include "common.wgsl"
#include "winograd_axes.wgsl"
#dtype XT 1
#dtype X4T 3

struct Params {
    // Input channels of the conv and the first one of this input part, its channels,
    // the block's first tile.
    ic: u32, ic0: u32, ics: u32, t0: u32,
    // Input axes; tiles in the block.
    id: u32, ih: u32, iw: u32, nb: u32,
    // Tiles per axis; tiles in the block rounded up to 4.
    ntz: u32, nty: u32, ntx: u32, nb4: u32,
    // Padding per axis; V's stride between rows (tiles per block, a multiple of 4).
    pd: u32, ph: u32, pw: u32, stride: u32,
}

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 4>;
@group(0) @binding(1) var<storage, read> x: array<XT>;     // this part: [ics, id, ih, iw]
// V [ξ, ic, stride / 4] vec4s in the executor's scratch texture (Bind::Scratch).
@group(0) @binding(2) var v: texture_storage_2d<rgba32float, write>;
// The input again, as vec4s, for ROWS.
@group(0) @binding(3) var<storage, read> x4: array<vec4<X4T>>;

// The 3D tiles' rows: the last axis is F(2, 3) with padding 1 and its length a multiple
// of 8, so a thread's 4 tiles are consecutive along it and their 10 inputs of a row are
// two aligned vec4s and their two neighbours (4 loads instead of 16).
override ROWS: bool = false;

fn read_params(o: u32) -> Params {
    let a = words[o];
    let b = words[o + 1u];
    let c = words[o + 2u];
    let d = words[o + 3u];
    return Params(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w, c.x, c.y, c.z, c.w, d.x, d.y, d.z, d.w);
}

// Input element (z, y, x) of channel row `row` (the channel's first element), 0
// outside the input or for a tile past the block (`live` false).
fn load(p: Params, row: u32, z: i32, y: i32, xx: i32, live: bool) -> f32 {
    let inside = live && z >= 0 && z < i32(p.id) && y >= 0 && y < i32(p.ih) && xx >= 0
        && xx < i32(p.iw);
    let idx = row + (u32(clamp(z, 0, i32(p.id) - 1)) * p.ih + u32(clamp(y, 0, i32(p.ih) - 1)))
        * p.iw + u32(clamp(xx, 0, i32(p.iw) - 1));
    return select(0.0, f32(x[idx]), inside);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = read_params(uniform_words(th.nwg));
    let t = thread_id(th);
    let groups = p.nb4 / 4u;
    if (t >= p.ics * groups) { return; }
    let ci = t / groups;
    let tl = (t % groups) * 4u;
    let row = ci * p.id * p.ih * p.iw;
    // Each tile's patch origin (z, y, x), and whether it is in the block.
    var org: array<vec3<i32>, 4>;
    var live: array<bool, 4>;
    for (var j = 0u; j < 4u; j++) {
        live[j] = tl + j < p.nb;
        let tile = min(p.t0 + tl + j, p.ntz * p.nty * p.ntx - 1u);
        let tc = vec3<u32>(tile / (p.ntx * p.nty), (tile / p.ntx) % p.nty, tile % p.ntx);
        let m = vec3<u32>(outputs_of(AZ), outputs_of(AY), outputs_of(AX));
        org[j] = vec3<i32>(tc * m) - vec3<i32>(vec3<u32>(p.pd, p.ph, p.pw));
    }

    var d: array<vec4<f32>, TILE_MAX>;
    if (ROWS) {
        // Input x of tile j at position c: 2 (tx0 + j) - 1 + c, tx0 = 4 k.
        let xs = org[0].z + 1;
        for (var a = 0u; a < AZ; a++) {
            let z = org[0].x + i32(a);
            for (var b = 0u; b < AY; b++) {
                let y = org[0].y + i32(b);
                let row_in = z >= 0 && z < i32(p.id) && y >= 0 && y < i32(p.ih);
                let base = row + (u32(clamp(z, 0, i32(p.id) - 1)) * p.ih
                                  + u32(clamp(y, 0, i32(p.ih) - 1))) * p.iw + u32(xs);
                let zero = vec4<f32>(0.0);
                let v0 = select(zero, vec4<f32>(x4[base / 4u]), row_in);
                let v1 = select(zero, vec4<f32>(x4[base / 4u + 1u]), row_in);
                let before = select(0.0, f32(x[max(base, 1u) - 1u]), row_in && xs > 0);
                let after = select(0.0, f32(x[min(base + 8u, row + p.id * p.ih * p.iw - 1u)]),
                                   row_in && xs + 8 < i32(p.iw));
                let o = (a * AY + b) * 4u;
                d[o] = vec4<f32>(before, v0.y, v0.w, v1.y);
                d[o + 1u] = vec4<f32>(v0.x, v0.z, v1.x, v1.z);
                d[o + 2u] = vec4<f32>(v0.y, v0.w, v1.y, v1.w);
                d[o + 3u] = vec4<f32>(v0.z, v1.x, v1.z, after);
            }
        }
    } else {
        for (var a = 0u; a < AZ; a++) {
            for (var b = 0u; b < AY; b++) {
                for (var c = 0u; c < AX; c++) {
                    let off = vec3<i32>(vec3<u32>(a, b, c));
                    var q: vec4<f32>;
                    for (var j = 0u; j < 4u; j++) {
                        let at = org[j] + off;
                        q[j] = load(p, row, at.x, at.y, at.z, live[j]);
                    }
                    d[(a * AY + b) * AX + c] = q;
                }
            }
        }
    }

    // Bᵀ along x (the last axis), y, then z, each line in place.
    for (var l = 0u; l < AZ * AY; l++) {
        let o = l * AX;
        if (AX == 6u) {
            let r = bt6(array<vec4<f32>, 6>(d[o], d[o + 1u], d[o + 2u], d[o + 3u], d[o + 4u], d[o + 5u]));
            for (var i = 0u; i < 6u; i++) { d[o + i] = r[i]; }
        } else {
            let r = bt4(array<vec4<f32>, 4>(d[o], d[o + 1u], d[o + 2u], d[o + 3u]));
            for (var i = 0u; i < 4u; i++) { d[o + i] = r[i]; }
        }
    }
    for (var l = 0u; l < AZ * AX; l++) {
        let o = (l / AX) * AY * AX + l % AX;
        let s = AX;
        let r = bt6(array<vec4<f32>, 6>(d[o], d[o + s], d[o + 2u * s], d[o + 3u * s], d[o + 4u * s],
                                        d[o + 5u * s]));
        for (var i = 0u; i < 6u; i++) { d[o + i * s] = r[i]; }
    }
    if (AZ == 6u) {
        for (var o = 0u; o < AY * AX; o++) {
            let s = AY * AX;
            let r = bt6(array<vec4<f32>, 6>(d[o], d[o + s], d[o + 2u * s], d[o + 3u * s],
                                            d[o + 4u * s], d[o + 5u * s]));
            for (var i = 0u; i < 6u; i++) { d[o + i * s] = r[i]; }
        }
    }

    let stride4 = p.stride / 4u;
    let col = tl / 4u;
    for (var xi = 0u; xi < AZ * AY * AX; xi++) {
        textureStore(v, scratch_at((xi * p.ic + p.ic0 + ci) * stride4 + col), d[xi]);
    }
}
