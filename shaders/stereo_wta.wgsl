// Winner-take-all over the path sums of one part of rows: the left disparity of least
// sum (ties to the smaller) refined by a parabola through its neighbours (-1 when a sum
// two or more disparities away comes within `uniqueness` percent), and the right
// image's integer disparity argmin_d S(x + d, y, d). Matches ops::stereo::reference::wta.
#include "common.wgsl"

struct Params { w: u32, d: u32, dws: u32, row0: u32, rows: u32, uniqueness: u32 }

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> sums: array<u32>;
@group(0) @binding(2) var<storage, read_write> left: array<f32>;
@group(0) @binding(3) var<storage, read_write> right: array<u32>;

fn sum_at(p: u32, d: u32) -> u32 {
    return (sums[p * params.dws + d / 2u] >> (16u * (d % 2u))) & 0xffffu;
}

@compute @workgroup_size(WG)
fn main(th: Thread) {
    let p = thread_id(th);
    if (p >= params.rows * params.w) { return; }
    let x = p % params.w;
    // Best over the words of this pixel's sums (two disparities a word).
    var best = 0u;
    var best_s = 0xffffffffu;
    let base = p * params.dws;
    for (var wd = 0u; wd < params.dws; wd++) {
        let sw = sums[base + wd];
        let lo = sw & 0xffffu;
        if (lo < best_s) { best_s = lo; best = 2u * wd; }
        let hi = sw >> 16u;
        if (2u * wd + 1u < params.d && hi < best_s) { best_s = hi; best = 2u * wd + 1u; }
    }
    var second = 0xffffffffu;
    for (var wd = 0u; wd < params.dws; wd++) {
        let sw = sums[base + wd];
        let d = 2u * wd;
        if (d + 1u < best || d > best + 1u) { second = min(second, sw & 0xffffu); }
        if (d + 1u < params.d && (d + 2u < best || d > best)) { second = min(second, sw >> 16u); }
    }
    // Sums are 16-bit, so both products stay below 2^32 (no second: always unique).
    let unique = second == 0xffffffffu || second * (100u - params.uniqueness) >= best_s * 100u;
    var disp = f32(best);
    if (!unique) {
        disp = -1.0;
    } else if (best > 0u && best + 1u < params.d) {
        let a = i32(sum_at(p, best - 1u));
        let c = i32(sum_at(p, best + 1u));
        let den = a + c - 2 * i32(best_s);
        if (den > 0) { disp += f32(a - c) / f32(2 * den); }
    }
    var rbest = 0u;
    var rbest_s = 0xffffffffu;
    let nd = min(params.d, params.w - x);
    for (var d = 0u; d < nd; d++) {
        let v = sum_at(p + d, d);
        if (v < rbest_s) { rbest_s = v; rbest = d; }
    }
    let g = params.row0 * params.w + p;
    left[g] = disp;
    right[g] = rbest;
}
