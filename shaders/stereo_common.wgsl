// Shared by the stereo kernels that read an image: the luminance of a packed RGB pixel
// (BT.601 weights in 8-bit fixed point, as ops::stereo::gray), clamped pixel reads and
// the census window.

fn gray(p: u32) -> u32 {
    return (77u * (p & 255u) + 150u * ((p >> 8u) & 255u) + 29u * ((p >> 16u) & 255u) + 128u) >> 8u;
}

// The index of pixel (x, y) of a w x h image, borders clamped (replicated).
fn clamped_pixel(x: i32, y: i32, w: u32, h: u32) -> u32 {
    return u32(clamp(y, 0, i32(h) - 1)) * w + u32(clamp(x, 0, i32(w) - 1));
}

// Neighbours in the census window, 9 wide and 7 high, its centre skipped.
const CENSUS_NEIGHBOURS: u32 = 62u;

// The offset (dx, dy) of neighbour k of the census window, row-major.
fn census_offset(k: u32) -> vec2<i32> {
    let j = select(k, k + 1u, k >= 31u);
    return vec2<i32>(i32(j % 9u) - 4, i32(j / 9u) - 3);
}
