//! The cpu backend's GEMM fast path against the plain references, odd and round shapes.
mod common;

use std::sync::Arc;

use sphere::ops::conv::Conv;
use sphere::ops::matmul::{Linear, MatMul};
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
