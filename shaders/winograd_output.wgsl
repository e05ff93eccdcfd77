// Winograd output transform (src/ops/conv/winograd_gpu.rs): one thread per (output
// channel, 4 consecutive tiles) of a block of tiles, y = (Aᵀ_z ⊗ Aᵀ_y ⊗ Aᵀ_x) M[·, oc, t]
// for each tile's AZ x AY x AX products (the 4 tiles as the components of vec4s), then
// the conv's epilogue y = relu(y + bias + residual) on the outputs inside the tensor.
#include "common.wgsl"
#include "winograd_axes.wgsl"
#dtype RT 3
#dtype YT 4
#dtype R4T 5
#dtype Y4T 6

struct Params {
    // Output channels of the conv and the first one of this output part, its channels,
    // the block's first tile.
    oc: u32, oc0: u32, ocs: u32, t0: u32,
    // Output axes; tiles in the block.
    od: u32, oh: u32, ow: u32, nb: u32,
    // Tiles per axis; M's stride between rows (tiles per block, a multiple of 4).
    ntz: u32, nty: u32, ntx: u32, stride: u32,
    // residual: 0 none, 1 from res / res4, 2 from y / y4 (the output is stored over
    // the residual: each element is read right before this thread overwrites it).
    relu: u32, residual: u32, pad0: u32, pad1: u32,
}

// The Params words, read through `uniform_words` (common.wgsl): see there why.
@group(0) @binding(0) var<uniform> words: array<vec4<u32>, 4>;
// M [ξ, oc, stride / 4] vec4s in the second scratch texture (Bind::Scratch).
@group(0) @binding(1) var m: texture_2d<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;    // this part's channels
@group(0) @binding(3) var<storage, read> res: array<RT>;      // this part: [ocs, od, oh, ow]
@group(0) @binding(4) var<storage, read_write> y: array<YT>;
// The residual and the output again, as vec4s, for OUT4 (y is then an unbound dummy,
// and y4 one without OUT4).
@group(0) @binding(5) var<storage, read> res4: array<vec4<R4T>>;
@group(0) @binding(6) var<storage, read_write> y4: array<vec4<Y4T>>;

// 3D (AX = 4, 2 outputs a tile along x) with output rows of a multiple of 8: a
// thread's 4 tiles, consecutive in one row of tiles, give 8 outputs a line, stored as
// two vec4s (on llvmpipe every storage access is a loop over the lanes). 2D tiles
// measured no faster with vec4 lines, and store scalars.
override OUT4: bool = false;

// The epilogue on the 4 outputs from element `idx` (a multiple of 4).
fn out4(p: Params, idx: u32, v: vec4<f32>, b: f32) {
    var val = v + b;
    if (p.residual == 1u) { val += vec4<f32>(res4[idx / 4u]); }
    if (p.residual == 2u) { val += vec4<f32>(y4[idx / 4u]); }
    if (p.relu != 0u) { val = max(val, vec4<f32>(0.0)); }
    y4[idx / 4u] = vec4<Y4T>(val);
}

fn read_params(o: u32) -> Params {
    let a = words[o];
    let b = words[o + 1u];
    let c = words[o + 2u];
    let d = words[o + 3u];
    return Params(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w, c.x, c.y, c.z, c.w, d.x, d.y, d.z, d.w);
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = read_params(uniform_words(th.nwg));
    let t = thread_id(th);
    let groups = (p.nb + 3u) / 4u;
    if (t >= p.ocs * groups) { return; }
    let o = t / groups;
    let tl = (t % groups) * 4u;

    var d: array<vec4<f32>, TILE_MAX>;
    let stride4 = p.stride / 4u;
    for (var xi = 0u; xi < AZ * AY * AX; xi++) {
        d[xi] = textureLoad(m, scratch_at((xi * p.oc + p.oc0 + o) * stride4 + tl / 4u), 0);
    }

    // Aᵀ along x (the last axis), y, then z; each line's outputs go to its first
    // positions.
    for (var l = 0u; l < AZ * AY; l++) {
        let q = l * AX;
        if (AX == 6u) {
            let r = at6(array<vec4<f32>, 6>(d[q], d[q + 1u], d[q + 2u], d[q + 3u], d[q + 4u], d[q + 5u]));
            for (var i = 0u; i < 4u; i++) { d[q + i] = r[i]; }
        } else {
            let r = at4(array<vec4<f32>, 4>(d[q], d[q + 1u], d[q + 2u], d[q + 3u]));
            for (var i = 0u; i < 2u; i++) { d[q + i] = r[i]; }
        }
    }
    let mx = outputs_of(AX);
    for (var l = 0u; l < AZ * mx; l++) {
        let q = (l / mx) * AY * AX + l % mx;
        let s = AX;
        let r = at6(array<vec4<f32>, 6>(d[q], d[q + s], d[q + 2u * s], d[q + 3u * s], d[q + 4u * s],
                                        d[q + 5u * s]));
        for (var i = 0u; i < 4u; i++) { d[q + i * s] = r[i]; }
    }
    if (AZ == 6u) {
        for (var l = 0u; l < 4u * mx; l++) {
            let q = (l / mx) * AX + l % mx;
            let s = AY * AX;
            let r = at6(array<vec4<f32>, 6>(d[q], d[q + s], d[q + 2u * s], d[q + 3u * s],
                                            d[q + 4u * s], d[q + 5u * s]));
            for (var i = 0u; i < 4u; i++) { d[q + i * s] = r[i]; }
        }
    }

    let mz = outputs_of(AZ);
    let plane = p.od * p.oh * p.ow;
    let b = bias[o];
    if (OUT4) {
        let tile = p.t0 + tl;
        let tc = vec3<u32>(tile / (p.ntx * p.nty), (tile / p.ntx) % p.nty, tile % p.ntx);
        for (var a = 0u; a < mz; a++) {
            let z = tc.x * mz + a;
            for (var r = 0u; r < 4u; r++) {
                let yy = tc.y * 4u + r;
                if (z < p.od && yy < p.oh) {
                    let q = (a * AY + r) * AX;
                    let idx = o * plane + (z * p.oh + yy) * p.ow + tc.z * 2u;
                    out4(p, idx, vec4<f32>(d[q].x, d[q + 1u].x, d[q].y, d[q + 1u].y), b);
                    out4(p, idx + 4u, vec4<f32>(d[q].z, d[q + 1u].z, d[q].w, d[q + 1u].w), b);
                }
            }
        }
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        if (tl + j >= p.nb) { break; }
        let tile = p.t0 + tl + j;
        let tc = vec3<u32>(tile / (p.ntx * p.nty), (tile / p.ntx) % p.nty, tile % p.ntx);
        for (var a = 0u; a < mz; a++) {
            let z = tc.x * mz + a;
            for (var r = 0u; r < 4u; r++) {
                let yy = tc.y * 4u + r;
                for (var c = 0u; c < mx; c++) {
                    let xx = tc.z * mx + c;
                    if (z < p.od && yy < p.oh && xx < p.ow) {
                        let idx = o * plane + (z * p.oh + yy) * p.ow + xx;
                        var val = d[(a * AY + r) * AX + c][j] + b;
                        if (p.residual == 1u) { val += f32(res[idx]); }
                        if (p.residual == 2u) { val += f32(y[idx]); }
                        if (p.relu != 0u) { val = max(val, 0.0); }
                        y[idx] = YT(val);
                    }
                }
            }
        }
    }
}
