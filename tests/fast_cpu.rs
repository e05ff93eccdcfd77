//! The cpu backend's GEMM fast path against the plain references, odd and round shapes.

use std::sync::Arc;

use sphere::ops::conv::Conv;
use sphere::ops::matmul::Linear;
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
    ] {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(k, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let conv =
            Conv::new(random_tensor(&wshape, 1), Some(random_values(oc, 2)), s, p).relu(true);
        check(
            &format!("conv {ic}->{oc} {dims:?} k{k} s{s}"),
            Op::Conv(conv),
            &[random_tensor(&xshape, 3)],
        );
    }
    let conv = Conv::new(random_tensor(&[6, 6, 3, 3, 3], 4), None, 1, 1).with_residual(true);
    check(
        "conv residual",
        Op::Conv(conv),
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
            Op::MatMul,
            &[random_tensor(&[m, k], 7), random_tensor(&[k, n], 8)],
        );
    }
    let lin = Linear {
        weight: Arc::new(random_tensor(&[11, 13], 9)),
        bias: Some(random_values(11, 10)),
        relu: true,
    };
    check("linear", Op::Linear(lin), &[random_tensor(&[17, 13], 11)]);
}

#[test]
fn head_fast_path_equals_the_reference_bit_for_bit() {
    use sphere::ops::head::HeadSplat;
    let (c, n, k) = (16, 20, 10);
    let f = random_tensor(&[c, 9, 7, 4], 12);
    let r = random_values(k * 11, 13);
    let mut g = Vec::new();
    for i in 0..k {
        let q = &r[i * 11 + 6..i * 11 + 10];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        g.extend([
            4.5 + 4.0 * r[i * 11],
            3.5 + 3.0 * r[i * 11 + 1],
            2.0 + 1.5 * r[i * 11 + 2],
        ]);
        g.extend((3..6).map(|j| 0.6 + 0.4 * r[i * 11 + j]));
        g.extend(q.iter().map(|v| v / norm));
        g.push(0.5 + 0.4 * r[i * 11 + 10]);
    }
    let gauss = sphere::HostTensor::f32(&[k, 11], g);
    let f_exp = random_tensor(&[k, n * 4], 14);
    let head = HeadSplat {
        upsample: 2,
        sh_degree: 1,
        classes: n,
        norm_weight: random_values(c, 15),
        norm_bias: random_values(c, 16),
        eps: 1e-5,
        linear_weight: Arc::new(random_values(n * c, 17)),
        linear_bias: random_values(n, 18),
        with_gaussians: true,
        keep_logits: true,
    };
    let want = head.cpu(&f, &gauss, &f_exp);
    let got = head.cpu_fast(&f, &gauss, &f_exp);
    assert_eq!(got, want);
    let touched = want[3].as_f32().iter().filter(|v| **v != 0.0).count();
    println!("{touched} of {} V_gauss values are non-zero", want[3].len());
    assert!(touched > 100, "the Gaussians must reach some voxels");
}
