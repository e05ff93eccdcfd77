// SGM path aggregation over one band of rows, one direction (dx, dy) a launch:
//   L(p, d) = C(p, d) + min(L(q, d), L(q, d±1) + P1, min_k L(q, k) + P2) - min_k L(q, k)
// with q = p - (dx, dy) (L = C where q is outside the image), and the sum over paths
// S(p, d) += L(p, d) in u16 pairs. Each thread walks one path line and keeps its D path
// costs in registers, so every pixel of a line is visited by exactly one thread: no
// atomics, and the result does not depend on scheduling.
//
// `rows`: horizontal paths, one thread per row of the band. `lines`: paths with dy != 0,
// one thread per line crossing the band, walked row by row; a line entering the band
// takes its path costs from `carry_in` (the last row of the band before), and the
// band's last row leaves them in `carry_out` for the next.
//
// A launch walks only steps [t0, t0 + steps) of its lines and parks the path costs in
// `state` (one row of D per line) for the next launch: llvmpipe stops every loop of an
// invocation after 65535 iterations in all (gallivm's loop limiter), and a whole
// 1241-pixel walk over 192 disparities needs far more.
#include "common.wgsl"

struct Params {
    w: u32, d: u32, dwc: u32, dws: u32,
    p1: u32, p2: u32, dx: i32, dy: i32,
    y0: u32, rows: u32, cost_row0: u32, sum_row0: u32,
    first: u32, has_prev: u32, t0: u32, steps: u32,
}

const INF: u32 = 0x3fffffffu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> cost: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;
@group(0) @binding(3) var<storage, read> carry_in: array<u32>;
@group(0) @binding(4) var<storage, read_write> carry_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> state: array<u32>;

fn add_sum(i: u32, v: u32) {
    if (params.first == 1u) { sums[i] = v; } else { sums[i] = sums[i] + v; }
}

// One disparity of the recursion: returns (new L, old L) and updates l[d].
fn cell(l: ptr<function, array<u32, 256>>, d: u32, c: u32, have: bool, left: u32,
        prev_min: u32) -> vec2<u32> {
    let cur = (*l)[d];
    var v = c;
    if (have) {
        var right = INF;
        if (d + 1u < params.d) { right = (*l)[d + 1u]; }
        v = c + min(min(cur, min(left, right) + params.p1), prev_min + params.p2) - prev_min;
    }
    (*l)[d] = v;
    return vec2<u32>(v, cur);
}

// One step of the recursion at pixel (x, y): updates the path costs `l` in place and
// returns their new minimum. `have` says whether `l` holds the previous pixel's costs.
// A cost word (4 disparities) an iteration, unrolled: one loop back-edge per word.
fn step(l: ptr<function, array<u32, 256>>, have: bool, prev_min: u32, x: u32, y: u32) -> u32 {
    let cbase = ((y - params.cost_row0) * params.w + x) * params.dwc;
    let sbase = ((y - params.sum_row0) * params.w + x) * params.dws;
    var left = INF;
    var new_min = INF;
    for (var wd = 0u; wd < params.dwc; wd++) {
        let cw = cost[cbase + wd];
        let d = 4u * wd;
        let a = cell(l, d, cw & 255u, have, left, prev_min);
        left = a.y;
        new_min = min(new_min, a.x);
        var lo = a.x;
        if (d + 1u < params.d) {
            let b = cell(l, d + 1u, (cw >> 8u) & 255u, have, left, prev_min);
            left = b.y;
            new_min = min(new_min, b.x);
            lo = lo | (b.x << 16u);
        }
        add_sum(sbase + 2u * wd, lo);
        if (d + 2u < params.d) {
            let e = cell(l, d + 2u, (cw >> 16u) & 255u, have, left, prev_min);
            left = e.y;
            new_min = min(new_min, e.x);
            var hi = e.x;
            if (d + 3u < params.d) {
                let f = cell(l, d + 3u, cw >> 24u, have, left, prev_min);
                left = f.y;
                new_min = min(new_min, f.x);
                hi = hi | (f.x << 16u);
            }
            add_sum(sbase + 2u * wd + 1u, hi);
        }
    }
    return new_min;
}

// Loads parked path costs (from `state` or `carry_in`) into `l`; returns their minimum.
fn load_state(l: ptr<function, array<u32, 256>>, line: u32) -> u32 {
    var m = INF;
    for (var d = 0u; d < params.d; d++) {
        let v = state[line * params.d + d];
        (*l)[d] = v;
        m = min(m, v);
    }
    return m;
}

fn save_state(l: ptr<function, array<u32, 256>>, line: u32) {
    for (var d = 0u; d < params.d; d++) { state[line * params.d + d] = (*l)[d]; }
}

@compute @workgroup_size(WG)
fn rows(th: Thread) {
    let i = thread_id(th);
    if (i >= params.rows) { return; }
    let y = params.y0 + i;
    var l: array<u32, 256>;
    var prev_min = 0u;
    if (params.t0 > 0u) { prev_min = load_state(&l, i); }
    let end = min(params.t0 + params.steps, params.w);
    for (var t = params.t0; t < end; t++) {
        var x = t;
        if (params.dx < 0) { x = params.w - 1u - t; }
        prev_min = step(&l, t > 0u, prev_min, x, y);
    }
    if (end < params.w) { save_state(&l, i); }
}

@compute @workgroup_size(WG)
fn lines(th: Thread) {
    let i = thread_id(th);
    var n = params.w;
    if (params.dx != 0) { n = params.w + params.rows - 1u; }
    if (i >= n) { return; }
    // Line i starts at column s in the band's first row (walk order) and moves dx a row.
    var s = i32(i);
    if (params.dx > 0) { s = s - i32(params.rows) + 1; }
    let w = i32(params.w);
    var l: array<u32, 256>;
    var prev_min = 0u;
    let end = min(params.t0 + params.steps, params.rows);
    for (var r = params.t0; r < end; r++) {
        var y = params.y0 + r;
        if (params.dy < 0) { y = params.y0 + params.rows - 1u - r; }
        let xi = s + params.dx * i32(r);
        if (xi < 0 || xi >= w) { continue; }
        let x = u32(xi);
        let qx = xi - params.dx;
        let q_inside = qx >= 0 && qx < w;
        var have = q_inside && r > 0u;
        if (r == params.t0 && have) {
            // The previous pixel was walked by the launch before.
            prev_min = load_state(&l, i);
        }
        if (r == 0u && q_inside && params.has_prev == 1u) {
            let base = u32(qx) * params.d;
            var m = INF;
            for (var d = 0u; d < params.d; d++) {
                let v = carry_in[base + d];
                l[d] = v;
                m = min(m, v);
            }
            prev_min = m;
            have = true;
        }
        prev_min = step(&l, have, prev_min, x, y);
        if (r + 1u == params.rows) {
            let base = x * params.d;
            for (var d = 0u; d < params.d; d++) { carry_out[base + d] = l[d]; }
        }
    }
    if (end < params.rows) {
        let xe = s + params.dx * i32(end - 1u);
        if (xe >= 0 && xe < w) { save_state(&l, i); }
    }
}
