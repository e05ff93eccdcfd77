// Shared by every kernel: the workgroup size, the builtins every entry point takes and
// the 2D-dispatch thread index. The executor spreads large launches over (x, y)
// workgroups because one dimension holds at most 65535; a thread's linear index is
// recovered here.

const WG: u32 = 64u;

// The invocation builtins of a kernel: `@compute @workgroup_size(WG) fn main(th: Thread)`.
struct Thread {
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
}

// The linear index of a thread of the launch.
fn thread_id(th: Thread) -> u32 {
    return (th.wid.x + th.wid.y * th.nwg.x) * WG + th.lid;
}

// The index of a kernel's first parameter word in its uniform array: always 0, but
// computed from the dispatch size (the executor's grids have one z layer), so no
// compiler can treat the loads as constant-offset uniforms. Mesa 22.3's lavapipe
// inlines constant-offset uniform values that steer loops and branches into a fresh
// shader variant at every dispatch, compiled anew each time and never freed (about
// 0.4 MiB and 10 ms a dispatch; README, Reliability). Kernels whose parameters steer
// their control flow that way (lift, tpv) read them through this index.
fn uniform_words(nwg: vec3<u32>) -> u32 {
    return nwg.z - 1u;
}

// Texel `i` of the executor's scratch texture (ops::launch::Bind::Scratch: rows of
// SCRATCH_WIDTH = 2048 texels).
const SCRATCH_SHIFT: u32 = 11u;

fn scratch_at(i: u32) -> vec2<u32> {
    return vec2<u32>(i & ((1u << SCRATCH_SHIFT) - 1u), i >> SCRATCH_SHIFT);
}
