// Deterministic top-K of a score array (see src/ops/topk.rs for the algorithm).
// work layout: [0] prefix, [1] mask, [2] remaining, [3] unused, then less[chunks],
// tie[chunks], less_offset[chunks], tie_offset[chunks], selected[K].
#include "common.wgsl"

struct Params { n: u32, k: u32, chunks: u32, shift: u32 }

const CHUNK: u32 = 256u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> scores: array<f32>;
@group(0) @binding(2) var<storage, read_write> indices: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> work: array<u32>;

// Ascending key for descending score; -0 and +0 share a key.
fn key(i: u32) -> u32 {
    let s = scores[i];
    var b = bitcast<u32>(s);
    if (s == 0.0) { b = 0u; }
    if ((b >> 31u) == 1u) { return b; }
    return b ^ 0x7fffffffu;
}

fn less_at(c: u32) -> u32 { return 4u + c; }
fn tie_at(c: u32) -> u32 { return 4u + params.chunks + c; }
fn less_off(c: u32) -> u32 { return 4u + 2u * params.chunks + c; }
fn tie_off(c: u32) -> u32 { return 4u + 3u * params.chunks + c; }
fn selected(j: u32) -> u32 { return 4u + 4u * params.chunks + j; }

@compute @workgroup_size(WG)
fn init(th: Thread) {
    if (thread_id(th) != 0u) { return; }
    work[0] = 0u;
    work[1] = 0u;
    work[2] = params.k;
    work[3] = 0u;
}

@compute @workgroup_size(WG)
fn clear_histogram(th: Thread) {
    let i = thread_id(th);
    if (i < 256u) { atomicStore(&hist[i], 0u); }
}

// Counts the keys that match the prefix found so far, by their next 8 bits.
@compute @workgroup_size(WG)
fn histogram(th: Thread) {
    let i = thread_id(th);
    if (i >= params.n) { return; }
    let k = key(i);
    if ((k & work[1]) != work[0]) { return; }
    atomicAdd(&hist[(k >> params.shift) & 255u], 1u);
}

// One thread: the bin holding the remaining-th smallest key extends the prefix.
@compute @workgroup_size(WG)
fn pick(th: Thread) {
    if (thread_id(th) != 0u) { return; }
    let remaining = work[2];
    var cum = 0u;
    for (var b = 0u; b < 256u; b++) {
        let c = atomicLoad(&hist[b]);
        if (cum + c >= remaining) {
            work[0] = work[0] | (b << params.shift);
            work[1] = work[1] | (255u << params.shift);
            work[2] = remaining - cum;
            return;
        }
        cum += c;
    }
}

// Per chunk: how many keys are below the threshold key T, and how many equal it.
@compute @workgroup_size(WG)
fn count(th: Thread) {
    let c = thread_id(th);
    if (c >= params.chunks) { return; }
    let t = work[0];
    var less = 0u;
    var tie = 0u;
    let end = min((c + 1u) * CHUNK, params.n);
    for (var i = c * CHUNK; i < end; i++) {
        let k = key(i);
        if (k < t) { less += 1u; } else if (k == t) { tie += 1u; }
    }
    work[less_at(c)] = less;
    work[tie_at(c)] = tie;
}

// One thread: exclusive prefix sums of the chunk counts.
@compute @workgroup_size(WG)
fn scan(th: Thread) {
    if (thread_id(th) != 0u) { return; }
    var less = 0u;
    var tie = 0u;
    for (var c = 0u; c < params.chunks; c++) {
        work[less_off(c)] = less;
        work[tie_off(c)] = tie;
        less += work[less_at(c)];
        tie += work[tie_at(c)];
    }
}

// Per chunk, in index order: keys below T go to their slots; the first `need` ties
// (lowest indices) fill the last slots.
@compute @workgroup_size(WG)
fn scatter(th: Thread) {
    let c = thread_id(th);
    if (c >= params.chunks) { return; }
    let t = work[0];
    let need = work[2];
    var less = work[less_off(c)];
    var tie = work[tie_off(c)];
    let end = min((c + 1u) * CHUNK, params.n);
    for (var i = c * CHUNK; i < end; i++) {
        let k = key(i);
        if (k < t) {
            work[selected(less)] = i;
            less += 1u;
        } else if (k == t) {
            if (tie < need) { work[selected(params.k - need + tie)] = i; }
            tie += 1u;
        }
    }
}

// Per selected element: its rank by (key, index) among the K is its output slot.
@compute @workgroup_size(WG)
fn rank(th: Thread) {
    let j = thread_id(th);
    if (j >= params.k) { return; }
    let i = work[selected(j)];
    let ki = key(i);
    var r = 0u;
    for (var m = 0u; m < params.k; m++) {
        let o = work[selected(m)];
        let ko = key(o);
        if (ko < ki || (ko == ki && o < i)) { r += 1u; }
    }
    indices[r] = i;
}
