//! The lifting's field-of-view decision on the image border is the same on the GPU as in
//! the CPU reference, also for voxels where a fused multiply-add would flip it.
//!
//! A voxel whose projected pixel lies within rounding of the image border (u = 0, u = W,
//! v = 0, v = H) is in or out of view depending on the last bit of `u = qx / qz`. The
//! reference computes `qx` as unfused f32 products and sums in SPEC order; a compiler
//! that contracted `a * b + c` into `fma(a, b, c)` (NIR's ffma fusion, as Mesa does for
//! hardware with FMA) would round differently. The test searches projections for
//! voxels whose decision differs between the unfused and the NIR-style fused evaluation,
//! and checks that the GPU agrees with the unfused one on all of them (and on every voxel
//! of the grid): lift.wgsl compiles without contraction on the test adapter.

mod common;

use sphere::ops::lift::{Lift, PROJ_STRIDE};
use sphere::ops::Op;
use sphere::selfcheck::random_values;
use sphere::HostTensor;

const GRID: [usize; 3] = [37, 29, 6];
const IMAGE: [usize; 2] = [61, 203];

fn lift() -> Lift {
    Lift {
        grid: GRID,
        origin: [0.0, -25.6, -2.0],
        voxel_size: 0.8,
        image: IMAGE,
        stride: 16.0,
    }
}

/// Whether voxel `v` is in view of `m` (12 values), with `fused` NIR-style contraction:
/// `p = fma(i + 0.5, vs, origin)`, `q = fma(m2, pz, fma(m1, py, m0 * px)) + m3`.
fn in_view(l: &Lift, m: &[f32], v: [usize; 3], fused: bool) -> bool {
    let p: [f32; 3] = std::array::from_fn(|k| {
        let i = v[k] as f32 + 0.5;
        if fused {
            i.mul_add(l.voxel_size, l.origin[k])
        } else {
            l.origin[k] + i * l.voxel_size
        }
    });
    let row = |r: usize| {
        let a = &m[4 * r..4 * r + 4];
        if fused {
            a[2].mul_add(p[2], a[1].mul_add(p[1], a[0] * p[0])) + a[3]
        } else {
            a[0] * p[0] + a[1] * p[1] + a[2] * p[2] + a[3]
        }
    };
    let (qx, qy, qz) = (row(0), row(1), row(2));
    let (u, w) = (qx / qz, qy / qz);
    qz > 0.1 && u >= 0.0 && u < IMAGE[1] as f32 && w >= 0.0 && w < IMAGE[0] as f32
}

/// A camera looking down +x (KITTI-like, fx ~ 200), with its principal point and
/// translation nudged by `seed` so that border crossings fall at varied positions.
fn projection(seed: u64) -> [f32; 12] {
    let r = random_values(6, seed);
    let f = 200.0 + 20.0 * r[0];
    let (cx, cy) = (101.5 + 30.0 * r[1], 30.5 + 10.0 * r[2]);
    // cam = (-y, -z, x) + t; pixel = K cam.
    let t = [0.3 * r[3], 1.7 + 0.2 * r[4], 0.27 + 0.1 * r[5]];
    [
        cx,
        -f,
        0.0,
        f * t[0] + cx * t[2],
        cy,
        0.0,
        -f,
        f * t[1] + cy * t[2],
        1.0,
        0.0,
        0.0,
        t[2],
    ]
}

/// The projection of `seed` with its row `row` translation moved, ulp by ulp, until
/// some voxel's pixel sits on the border `at` (u = 0 or W for row 0, v = 0 or H for row
/// 1) closely enough that fusing flips its decision; `None` if no step does.
fn border_projection(seed: u64, row: usize, at: f32) -> Option<[f32; 12]> {
    let l = lift();
    let [gx, gy, gz] = GRID;
    let r = random_values(3, seed + 77);
    let vox = [
        ((r[0] * 0.5 + 0.5) * (gx - 1) as f32) as usize,
        ((r[1] * 0.5 + 0.5) * (gy - 1) as f32) as usize,
        ((r[2] * 0.5 + 0.5) * (gz - 1) as f32) as usize,
    ];
    let mut m = projection(seed);
    let p: [f32; 3] = std::array::from_fn(|k| l.origin[k] + (vox[k] as f32 + 0.5) * l.voxel_size);
    let q = |m: &[f32; 12], r: usize| {
        m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3]
    };
    // Shift the row's translation so that the pixel lands on the border.
    m[4 * row + 3] += at * q(&m, 2) - q(&m, row);
    let base = m[4 * row + 3];
    for k in 0..200i32 {
        for sign in [1i32, -1] {
            let mut c = m;
            c[4 * row + 3] = f32::from_bits((base.to_bits() as i32 + sign * k) as u32);
            if in_view(&l, &c, vox, false) != in_view(&l, &c, vox, true) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn border_voxels_get_the_reference_fov_decision_on_the_gpu() {
    let l = lift();
    let [gx, gy, gz] = GRID;
    let (hf, wf) = (IMAGE[0].div_ceil(16), IMAGE[1].div_ceil(16));
    let mut flips = 0;
    let mut tried = 0;
    let borders = [
        (0, 0.0),
        (0, IMAGE[1] as f32),
        (1, 0.0),
        (1, IMAGE[0] as f32),
    ];
    for seed in 0..400u64 {
        let (row, at) = borders[seed as usize % 4];
        let Some(m) = border_projection(seed, row, at) else {
            continue;
        };
        tried += 1;
        let voxels: Vec<usize> = (0..gx * gy * gz)
            .filter(|&v| {
                let vox = [v / (gy * gz), (v / gz) % gy, v % gz];
                in_view(&l, &m, vox, false) != in_view(&l, &m, vox, true)
            })
            .collect();
        let mut proj = vec![0.0f32; PROJ_STRIDE];
        proj[..12].copy_from_slice(&m);
        proj[12] = 1.0;
        let inputs = [
            HostTensor::f32(&[1, 3, hf, wf], random_values(3 * hf * wf, seed + 9)),
            HostTensor::f32(&[1, PROJ_STRIDE], proj),
        ];
        let (got, want) = common::run_node_outputs(common::ctx(), Op::new(l.clone()), &inputs, 2);
        // The reference decides as the unfused evaluation does.
        for &v in &voxels {
            let vox = [v / (gy * gz), (v / gz) % gy, v % gz];
            assert_eq!(want[1].as_u32()[v], u32::from(in_view(&l, &m, vox, false)));
        }
        assert_eq!(
            got[1].as_u32(),
            want[1].as_u32(),
            "seed {seed}: fov differs"
        );
        assert_eq!(
            got[0].as_f32(),
            want[0].as_f32(),
            "seed {seed}: lifted values differ"
        );
        flips += voxels.len();
        if flips >= 24 && tried >= 8 {
            break;
        }
    }
    println!("{flips} voxels whose fov a fused multiply-add would flip, in {tried} projections");
    assert!(flips >= 24, "found only {flips} border voxels to check");
}

#[test]
fn the_cpu_backends_threaded_lift_equals_the_reference_bit_for_bit() {
    let l = lift();
    let (hf, wf) = (IMAGE[0].div_ceil(16), IMAGE[1].div_ceil(16));
    // Two frames (the second a nudged camera), 5 channels.
    let mut proj = vec![0.0f32; 2 * PROJ_STRIDE];
    for (t, seed) in [3u64, 8].into_iter().enumerate() {
        proj[t * PROJ_STRIDE..t * PROJ_STRIDE + 12].copy_from_slice(&projection(seed));
        proj[t * PROJ_STRIDE + 12] = 1.0;
    }
    let feats = HostTensor::f32(&[2, 5, hf, wf], random_values(10 * hf * wf, 41));
    let proj = HostTensor::f32(&[2, PROJ_STRIDE], proj);
    let op = Op::new(l);
    let want = op.cpu(&[&feats, &proj]);
    let got = op.cpu_fast(&[&feats, &proj]);
    let seen = want[1].as_u32().iter().filter(|&&v| v == 1).count();
    println!("{seen} of {} voxels in view of frame 0", want[1].len());
    assert!(
        seen > 100 && seen < want[1].len(),
        "the test camera must see part of the grid"
    );
    assert_eq!(got, want);
}
