// Shared by the stereo kernels that read an image: the luminance of a packed RGB pixel
// (BT.601 weights in 8-bit fixed point, as ops::stereo::gray).

fn gray(p: u32) -> u32 {
    return (77u * (p & 255u) + 150u * ((p >> 8u) & 255u) + 29u * ((p >> 16u) & 255u) + 128u) >> 8u;
}
