// Trilinear source taps along one axis, align_corners=False (PyTorch): output index d
// of an axis upsampled by u from n samples reads i0 and i1 with weight l on i1, where
// s = max((d + 0.5) / u - 0.5, 0), i0 = min(floor(s), n - 1), i1 = min(i0 + 1, n - 1).
// Shared by upsample3d.wgsl and head.wgsl.

struct Axis { i0: u32, i1: u32, l: f32 }

fn trilinear_axis(d: u32, n: u32, u: u32) -> Axis {
    let s = max((f32(d) + 0.5) / f32(u) - 0.5, 0.0);
    let i0 = min(u32(floor(s)), n - 1u);
    return Axis(i0, min(i0 + 1u, n - 1u), s - f32(i0));
}
