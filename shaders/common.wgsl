// Shared by every kernel: the workgroup size and the 2D-dispatch thread index.
// The executor spreads large launches over (x, y) workgroups because one dimension
// holds at most 65535; a thread's linear index is recovered here.

const WG: u32 = 64u;

fn thread_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}
