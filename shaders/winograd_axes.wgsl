// The Winograd transforms of the GPU kernels (winograd_input.wgsl,
// winograd_output.wgsl), as src/ops/winograd.rs defines them, on vec4s: the four
// components are four tiles. Per axis α transformed positions: 6 for F(4, 3), 4 for
// F(2, 3), 1 for a 1-tap axis. The α are pipeline constants; the op runs two shapes,
// F(4,3) x F(4,3) x F(2,3) (3D) and 1 x F(4,3) x F(4,3) (2D).
//
// The matrices are written out as sums (Lavin & Gray's F(4, 3) points 0, ±1, ±2, ∞;
// F(2, 3) 0, ±1, ∞) rather than looked up: on llvmpipe a lookup in a constant array
// is a per-lane load.

override AZ: u32 = 6u;
override AY: u32 = 6u;
override AX: u32 = 4u;

// Points of a tile [AZ, AY, AX], at most 6 x 6 x 4.
const TILE_MAX: u32 = 144u;

// Bᵀ of F(4, 3) on 6 values.
fn bt6(d: array<vec4<f32>, 6>) -> array<vec4<f32>, 6> {
    return array<vec4<f32>, 6>(
        4.0 * d[0] - 5.0 * d[2] + d[4],
        -4.0 * (d[1] + d[2]) + d[3] + d[4],
        4.0 * (d[1] - d[2]) - d[3] + d[4],
        -2.0 * (d[1] - d[3]) - d[2] + d[4],
        2.0 * (d[1] - d[3]) - d[2] + d[4],
        4.0 * d[1] - 5.0 * d[3] + d[5]);
}

// Bᵀ of F(2, 3) on 4 values.
fn bt4(d: array<vec4<f32>, 4>) -> array<vec4<f32>, 4> {
    return array<vec4<f32>, 4>(d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]);
}

// Aᵀ of F(4, 3): 4 outputs of 6 products.
fn at6(d: array<vec4<f32>, 6>) -> array<vec4<f32>, 4> {
    let s12 = d[1] + d[2];
    let d12 = d[1] - d[2];
    let s34 = d[3] + d[4];
    let d34 = d[3] - d[4];
    return array<vec4<f32>, 4>(d[0] + s12 + s34, d12 + 2.0 * d34, s12 + 4.0 * s34,
                               d12 + 8.0 * d34 + d[5]);
}

// Aᵀ of F(2, 3): 2 outputs of 4 products.
fn at4(d: array<vec4<f32>, 4>) -> array<vec4<f32>, 2> {
    return array<vec4<f32>, 2>(d[0] + d[1] + d[2], d[1] - d[2] - d[3]);
}

// Outputs per tile along an axis of α positions.
fn outputs_of(alpha: u32) -> u32 {
    return select(alpha - 2u, 1u, alpha == 1u);
}
