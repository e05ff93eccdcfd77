// The geometry both direct convolution kernels (conv.wgsl, conv_tiled.wgsl) start
// their Params with, as src/ops/conv/launches.rs writes it: input channels and axes
// (depth, height, width), output channels and axes, then kernel, stride and padding
// per axis. Padded to 16 bytes: a struct member of a uniform struct must be.

struct ConvGeom {
    ic: u32, id: u32, ih: u32, iw: u32,
    oc: u32, od: u32, oh: u32, ow: u32,
    kd: u32, kh: u32, kw: u32,
    sd: u32, sh: u32, sw: u32,
    pd: u32, ph: u32, pw: u32,
    pad0: u32, pad1: u32, pad2: u32,
}
