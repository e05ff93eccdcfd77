// The uniform parameters of the voxel head's two passes (head_bin.wgsl, head.wgsl), as
// src/ops/head.rs writes them, and the output tile edge of the Gaussian bins.
struct Params {
    c: u32, x: u32, y: u32, z: u32,
    u: u32, n: u32, degree: u32, k: u32,
    tx: u32, ty: u32, tz: u32,
    eps: f32, with_gaussians: u32, keep_logits: u32,
    // head.wgsl's blocks per axis and the grid offset of blocks and tiles (below),
    // the same along every axis.
    bx: u32, by: u32, bz: u32, o: u32,
    // head.wgsl's launch: blocks bx0 .. bx0 + nbx along x; with TEX, F_fused's
    // x-slices fx0 .. fx0 + sx staged in the scratch texture.
    bx0: u32, nbx: u32, fx0: u32, sx: u32,
    // head.wgsl with FTEX: F_exp staged in the scratch texture from texel goff on.
    goff: u32, pad0: u32, pad1: u32, pad2: u32,
}

// Output voxel a lies in tile (a + o) / TILE along an axis of offset o.
const TILE: u32 = 8u;
