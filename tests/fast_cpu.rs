//! The cpu backend's GEMM fast path against the plain references, odd and round shapes.
mod common;

use std::sync::Arc;

use sphere::ops::conv::Conv;
use sphere::ops::matmul::{Linear, MatMul};
use sphere::ops::winograd::{self, Axis};
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};

fn check(label: &str, op: Op, ins: &[sphere::HostTensor]) {
    let refs: Vec<&sphere::HostTensor> = ins.iter().collect();
    let want = op.cpu(&refs).remove(0);
    let got = op.cpu_fast(&refs).remove(0);
    let err = got.max_abs_diff(&want);
    let tol = 1e-5 + 1e-5 * want.max_abs();
    println!("{label}: max abs error {err:.3e} (tolerance {tol:.3e})");
    assert!(err <= tol, "{label}: {err} > {tol}");
}

#[test]
fn conv_fast_path_matches_the_reference() {
    for (ic, oc, dims, k, s, p) in [
        (5, 7, vec![17, 13, 5], 3, 1, 1),
        (6, 5, vec![17, 13, 5], 3, 2, 1),
        (9, 3, vec![17, 13, 5], 1, 1, 0),
        (16, 16, vec![8, 8, 8], 1, 2, 0),
        (3, 8, vec![37, 53], 7, 2, 3),
        (13, 9, vec![31, 29], 3, 2, 1),
        (8, 16, vec![16, 16], 1, 1, 0),
        // 160 x 27 rows: two im2col chunks (970 + 317 positions), split mid-row.
        (160, 5, vec![9, 11, 13], 3, 1, 1),
    ] {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(k, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let conv =
            Conv::new(random_tensor(&wshape, 1), Some(random_values(oc, 2)), s, p).relu(true);
        check(
            &format!("conv {ic}->{oc} {dims:?} k{k} s{s}"),
            Op::new(conv),
            &[random_tensor(&xshape, 3)],
        );
    }
    let conv = Conv::new(random_tensor(&[6, 6, 3, 3, 3], 4), None, 1, 1).with_residual(true);
    check(
        "conv residual",
        Op::new(conv),
        &[
            random_tensor(&[6, 9, 7, 5], 5),
            random_tensor(&[6, 9, 7, 5], 6),
        ],
    );
}

#[test]
fn matmul_and_linear_fast_path_match_the_reference() {
    for (m, k, n) in [(17, 13, 5), (1, 1, 1), (64, 64, 64), (301, 20, 36)] {
        check(
            &format!("matmul {m}x{k}x{n}"),
            Op::new(MatMul),
            &[random_tensor(&[m, k], 7), random_tensor(&[k, n], 8)],
        );
    }
    let lin = Linear {
        weight: Arc::new(random_tensor(&[11, 13], 9)),
        bias: Some(random_values(11, 10)),
        relu: true,
    };
    check("linear", Op::new(lin), &[random_tensor(&[17, 13], 11)]);
}

#[test]
fn head_fast_path_equals_the_reference_bit_for_bit() {
    let (op, ins) = common::head_case(16, 10, [4.0, 3.0, 1.5]);
    let [f, gauss, f_exp] = [&ins[0], &ins[1], &ins[2]];
    let want = op.cpu(&[f, gauss, f_exp]);
    // What the cpu backend runs for the node.
    let got = op.cpu_fast(&[f, gauss, f_exp]);
    assert_eq!(got, want);
    let touched = want[3].as_f32().iter().filter(|v| **v != 0.0).count();
    println!("{touched} of {} V_gauss values are non-zero", want[3].len());
    assert!(touched > 100, "the Gaussians must reach some voxels");
}

/// Runs `conv` through the Winograd path with the given per-axis algorithms.
fn winograd(conv: &Conv, axes: [Axis; 3], ins: &[sphere::HostTensor]) -> sphere::HostTensor {
    let g = conv.geom(&ins[0].shape).unwrap();
    let u = winograd::transform_weights(conv.weight.as_f32(), g.oc, g.ic, g.k, &axes);
    winograd::conv(conv, axes, &u, &ins[0], ins.get(1))
}

#[test]
fn winograd_convolutions_match_the_direct_reference() {
    // (input channels, output channels, spatial dims, kernel, padding per axis, residual)
    type Case = (usize, usize, Vec<usize>, Vec<usize>, Vec<usize>, bool);
    let cases: Vec<Case> = vec![
        (5, 7, vec![17, 13, 5], vec![3, 3, 3], vec![1, 1, 1], false),
        (4, 3, vec![6, 10, 5], vec![3, 3, 3], vec![0, 0, 0], true),
        // Several blocks (3 with F(4,4,2)) and edge tiles on every axis.
        (
            160,
            3,
            vec![41, 39, 11],
            vec![3, 3, 3],
            vec![1, 1, 1],
            false,
        ),
        // A 3D conv with a 1-tap axis (the identity there), padded on it.
        (3, 4, vec![5, 9, 7], vec![1, 3, 3], vec![1, 1, 1], true),
        (5, 6, vec![31, 29], vec![3, 3], vec![1, 1], true),
        // An axis shorter than a tile, and runs that split a plane (3 tiles a row).
        (7, 5, vec![3, 50], vec![3, 3], vec![1, 1], false),
        (2, 3, vec![700, 9], vec![3, 3], vec![1, 1], false),
    ];
    let mut worst = 0.0f32;
    for (i, (ic, oc, dims, k, p, residual)) in cases.into_iter().enumerate() {
        let seed = 20 + 4 * i as u64;
        let mut wshape = vec![oc, ic];
        wshape.extend(&k);
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let mut conv = Conv::new(
            random_tensor(&wshape, seed),
            Some(random_values(oc, seed + 1)),
            1,
            0,
        )
        .relu(true)
        .with_residual(residual);
        conv.padding = p.clone();
        let mut ins = vec![random_tensor(&xshape, seed + 2)];
        if residual {
            ins.push(random_tensor(&conv.out_shape(&xshape).unwrap(), seed + 3));
        }
        let g = conv.geom(&xshape).unwrap();
        let chosen = winograd::axes(&g).expect("Winograd applies to a stride-1 3x3(x3) conv");
        let refs: Vec<&sphere::HostTensor> = ins.iter().collect();
        let want = conv.reference(&ins[0], ins.get(1));
        // The engine's choice through the cpu backend's dispatch, then every
        // combination of F(2,3) and F(4,3) on the 3-tap axes.
        let mut runs = vec![(chosen, Op::new(conv.clone()).cpu_fast(&refs).remove(0))];
        for bits in 0..8u32 {
            if (0..3).any(|a| g.k[a] == 1 && bits & (1 << a) != 0) {
                continue;
            }
            let axes = [0, 1, 2].map(|a| match (g.k[a], bits & (1 << a) != 0) {
                (1, _) => winograd::F1,
                (_, true) => winograd::F4,
                (_, false) => winograd::F2,
            });
            runs.push((axes, winograd(&conv, axes, &ins)));
        }
        for (i, (axes, got)) in runs.iter().enumerate() {
            let err = got.max_abs_diff(&want);
            let rel = err / want.max_abs();
            worst = worst.max(rel);
            let m = axes.map(|a| a.m);
            let how = if i == 0 { "(the engine's choice)" } else { "" };
            println!(
                "winograd {ic}->{oc} {dims:?} k{k:?} p{p:?} F{m:?} {how}: max abs error {err:.3e} ({rel:.2e} of max |y|)"
            );
            assert!(
                err <= 1e-5 + 1e-4 * want.max_abs(),
                "{err} against max |y| {}",
                want.max_abs()
            );
        }
    }
    println!("worst relative error {worst:.2e}");
}

/// Ops whose cpu backend path splits the work over threads: the same bytes as the
/// reference (each value is computed alone, in the same order).
#[test]
fn threaded_cpu_ops_equal_their_references_bit_for_bit() {
    use sphere::ops::pool::{MaxAxis, MaxPool2d};
    use sphere::ops::tpv::TpvFuse;
    use sphere::ops::upsample::Upsample3d;
    let (c, x, y, z) = (5, 9, 7, 6);
    let tpv_ins = [
        random_tensor(&[3, x, y, z], 50),
        random_tensor(&[c, x, y], 51),
        random_tensor(&[c, y, z], 52),
        random_tensor(&[c, x, z], 53),
        random_tensor(&[c, x, y, z], 54),
    ];
    let (lift, lift_ins) = common::lift_case(c, 60);
    let cases: Vec<(&str, Op, Vec<sphere::HostTensor>)> = vec![
        ("lift", Op::new(lift), lift_ins),
        (
            "upsample x2",
            Op::new(Upsample3d::new(2)),
            vec![random_tensor(&[c, x, y, z], 55)],
        ),
        (
            "upsample x4",
            Op::new(Upsample3d::new(4)),
            vec![random_tensor(&[3, 5, 3, 2], 56)],
        ),
        (
            "maxpool 3/2",
            Op::new(MaxPool2d {
                kernel: 3,
                stride: 2,
                padding: 1,
            }),
            vec![random_tensor(&[7, 31, 45], 57)],
        ),
        (
            "max over axis 1",
            Op::new(MaxAxis { axis: 1 }),
            vec![random_tensor(&[c, x, y, z], 58)],
        ),
        (
            "max over axis 3",
            Op::new(MaxAxis { axis: 3 }),
            vec![random_tensor(&[c, x, y, z], 59)],
        ),
        (
            "tpv fuse cosine",
            Op::new(TpvFuse {
                cosine: true,
                keep_tpv: true,
            }),
            tpv_ins.to_vec(),
        ),
        (
            "tpv fuse dot, no F_tpv",
            Op::new(TpvFuse {
                cosine: false,
                keep_tpv: false,
            }),
            tpv_ins.to_vec(),
        ),
        (
            "upsample x2 adding a residual",
            Op::new(Upsample3d::adding(2)),
            vec![
                random_tensor(&[c, x, y, z], 61),
                random_tensor(&[c, 2 * x, 2 * y, 2 * z], 62),
            ],
        ),
    ];
    for (label, op, ins) in cases {
        let refs: Vec<&sphere::HostTensor> = ins.iter().collect();
        let (want, got) = (op.cpu(&refs), op.cpu_fast(&refs));
        assert_eq!(got, want, "{label}");
        assert!(
            want[0].max_abs() > 0.0,
            "{label}: a zero output proves nothing"
        );
        if label == "lift" {
            // Some voxels in view, some not: both branches of the FOV mask are exercised.
            let seen = want[1].as_u32().iter().filter(|&&m| m == 1).count();
            assert!(
                seen > 0 && seen < want[1].as_u32().len(),
                "{seen} voxels in view"
            );
        }
    }
}
