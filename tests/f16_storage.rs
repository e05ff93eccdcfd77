//! f16 storage (SPEC §3, §9): kernels that store f16 tensors against the CPU references
//! on the same f16 values. Both sum in f32 and round the output once, so they may differ
//! only where the two f32 sums fall on different sides of an f16 rounding boundary.

mod common;

use std::sync::Arc;

use sphere::ops::cast::cast_cpu;
use sphere::ops::conv::Conv;
use sphere::ops::gather::GatherColumns;
use sphere::ops::pool::MaxAxis;
use sphere::ops::reduce::Softmax;
use sphere::ops::upsample::Upsample3d;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, GpuContext, HostTensor};

fn half(t: &HostTensor) -> HostTensor {
    cast_cpu(t, DType::F16)
}

fn values(t: &HostTensor) -> Vec<f32> {
    match t.dtype() {
        DType::F16 => cast_cpu(t, DType::F32).as_f32().to_vec(),
        _ => t.as_f32().to_vec(),
    }
}

/// Every element within one f16 step of the reference, and nearly all bit-equal: a
/// kernel that rounded its partial sums to f16 would differ in many more.
fn assert_f16_close(label: &str, got: &HostTensor, want: &HostTensor) {
    assert_eq!(got.dtype(), DType::F16, "{label}: output dtype");
    assert_eq!(want.dtype(), DType::F16, "{label}: reference dtype");
    let (g, w) = (values(got), values(want));
    let max = w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let mut differ = 0usize;
    for (i, (a, b)) in g.iter().zip(&w).enumerate() {
        // The spacing of f16 values at |b| is at most 2^-10 |b|; below the normal
        // range it is 2^-24.
        let step = (b.abs() * 2f32.powi(-10)).max(2f32.powi(-24));
        assert!(
            (a - b).abs() <= step + 1e-6 * max,
            "{label}: element {i} is {a}, reference {b}"
        );
        differ += (a != b) as usize;
    }
    let share = differ as f64 / w.len() as f64;
    println!(
        "{label}: {} values, {differ} differ by one f16 step ({:.2}%)",
        w.len(),
        100.0 * share
    );
    assert!(share <= 0.03, "{label}: {:.2}% differ", 100.0 * share);
}

fn check_f16(ctx: &Arc<GpuContext>, label: &str, op: Op, inputs: &[HostTensor]) {
    let (got, want) = common::run_both_on(ctx, op, inputs);
    assert_f16_close(label, &got, &want);
}

type Case = (&'static str, usize, usize, Vec<usize>, usize, usize, usize);

/// Odd and round shapes, every tiled entry point (general, k3s1 aligned and not, 1x1
/// flattened and strided), input-channel chunks (40 x 27 taps overflows one uniform
/// array: the f32 scratch carries the partial sums), f16 and f32 inputs and residuals.
#[test]
fn conv_with_f16_storage_matches_the_reference() {
    // (name, IC, OC, spatial dims, kernel, stride, padding)
    let cases: [Case; 8] = [
        ("3d k3 odd", 5, 7, vec![17, 13, 5], 3, 1, 1),
        ("3d k3 aligned", 8, 16, vec![6, 6, 8], 3, 1, 1),
        ("3d k3 stride 2", 6, 5, vec![17, 13, 5], 3, 2, 1),
        ("3d 40 channels, chunks", 40, 19, vec![5, 6, 8], 3, 1, 1),
        ("3d 1x1", 9, 3, vec![17, 13, 5], 1, 1, 0),
        ("3d 1x1 stride 2", 16, 16, vec![8, 8, 8], 1, 2, 0),
        ("2d k7 stride 2", 3, 8, vec![23, 37], 7, 2, 3),
        ("2d k3 no padding", 12, 17, vec![9, 11], 3, 1, 0),
    ];
    for (i, (name, ic, oc, dims, k, s, p)) in cases.into_iter().enumerate() {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(k, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let x = random_tensor(&xshape, 60 + i as u64);
        let conv = Conv::new(
            random_tensor(&wshape, 70 + i as u64),
            Some(random_values(oc, 80 + i as u64)),
            s,
            p,
        )
        .relu(i % 2 == 0)
        .storing(DType::F16)
        // The direct kernels (Winograd's f16 path: tests/winograd_gpu.rs).
        .winograd(false);
        let yshape = conv.out_shape(&xshape).unwrap();
        // f16 input and (odd cases) an f32 input; with and without a residual.
        let x_in = if i % 3 == 2 { x.clone() } else { half(&x) };
        let mut ins = vec![x_in];
        let mut conv = conv;
        if s == 1 && i % 2 == 1 {
            let r = random_tensor(&yshape, 90 + i as u64);
            ins.push(if i % 4 == 1 { half(&r) } else { r });
            conv = conv.with_residual(true);
        }
        let label = format!("{name} {ic}->{oc} {dims:?} k{k} s{s} p{p}");
        check_f16(common::ctx(), &label, Op::new(conv.clone()), &ins);
        check_f16(
            common::plain_ctx(),
            &format!("{label} (portable)"),
            Op::new(conv),
            &ins,
        );
    }
}

/// A 1x1 f16 conv on the portable GEMM path (pointwise.wgsl: IC, positions % 4 == 0).
#[test]
fn pointwise_conv_with_f16_storage() {
    let conv = Conv::new(
        random_tensor(&[13, 16, 1, 1, 1], 100),
        Some(random_values(13, 101)),
        1,
        0,
    )
    .relu(true)
    .with_residual(true)
    .storing(DType::F16);
    let x = half(&random_tensor(&[16, 7, 8, 4], 102));
    let r = half(&random_tensor(&[13, 7, 8, 4], 103));
    let ins = [x, r];
    assert_eq!(
        common::dispatches(common::plain_ctx(), Op::new(conv.clone()), &ins),
        1
    );
    check_f16(common::plain_ctx(), "pointwise f16", Op::new(conv), &ins);
}

/// Inputs split over several bindings: with an f16 output the tiled kernel runs block
/// by block through the scratch; the portable kernel refuses with a clear error.
#[test]
fn split_input_with_f16_output() {
    let (ic, oc, d) = (48, 20, [6, 5, 7]);
    let conv = Conv::new(
        random_tensor(&[oc, ic, 3, 3, 3], 110),
        Some(random_values(oc, 111)),
        1,
        1,
    )
    .relu(true)
    .storing(DType::F16)
    .winograd(false);
    let x = half(&random_tensor(&[ic, d[0], d[1], d[2]], 112));
    // 48 channels of 210 f16 values, 420 bytes each: 16 KiB bindings hold 39 channels
    // (two parts, the first in two chunks), and the scratch of 16 x 210 f32.
    let small = common::small_binding_ctx(16384);
    // Only the subgroup kernel sums split inputs into an f16 output; llvmpipe has no
    // subgroups of 8 at LP_NATIVE_VECTOR_WIDTH=128 (4 lanes).
    if small.caps().subgroups {
        check_f16(
            &small,
            "split input, tiled",
            Op::new(conv.clone()),
            std::slice::from_ref(&x),
        );
    } else {
        eprintln!("split input, tiled: skipped, the adapter has no subgroups of 8 lanes");
    }
    let portable = common::small_binding_ctx_with(16384, true);
    let mut g = sphere::Graph::new();
    let xv = g.input("x", &x.shape, DType::F16);
    let y = g.add("conv", Op::new(conv), &[xv]).unwrap();
    g.output(y);
    let err = match sphere::graph::gpu::GpuExecutor::new(&portable, g) {
        Ok(_) => panic!("the portable kernel cannot sum split inputs into an f16 output"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("f16 output"), "{err}");
}

/// Compares the first `keep` outputs but the scratch ones in `skip`: f16 ones within
/// one f16 step, f32 ones within SPEC §9's f32 tolerance (they are computed in f32 from
/// the same f16 inputs), integers equal. Returns the GPU's outputs.
fn check_outputs(
    ctx: &Arc<GpuContext>,
    label: &str,
    op: Op,
    inputs: &[HostTensor],
    keep: usize,
    skip: &[usize],
) -> Vec<HostTensor> {
    let (got, want) = common::run_node_outputs(ctx, op, inputs, keep);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        if skip.contains(&i) {
            continue;
        }
        let label = format!("{label} output {i}");
        match w.dtype() {
            DType::F16 => assert_f16_close(&label, g, w),
            DType::F32 => {
                common::assert_close(&label, g, w, 1e-5, 1e-5);
            }
            _ => assert_eq!(g, w, "{label}"),
        }
    }
    got
}

#[test]
fn pools_upsampling_and_softmax_store_f16() {
    use sphere::ops::pool::MaxPool2d;
    let pool = Op::new(MaxPool2d {
        kernel: 3,
        stride: 2,
        padding: 1,
    });
    for shape in [[5, 17, 13], [8, 32, 32]] {
        let x = half(&random_tensor(&shape, 120));
        check_outputs(
            common::ctx(),
            &format!("maxpool {shape:?}"),
            pool.clone(),
            &[x],
            1,
            &[],
        );
    }
    for axis in 1..4 {
        let x = half(&random_tensor(&[5, 17, 13, 5], 121));
        check_outputs(
            common::ctx(),
            &format!("max axis {axis}"),
            Op::new(MaxAxis { axis }),
            &[x],
            1,
            &[],
        );
    }
    for (shape, u) in [([3, 17, 13, 5], 2), ([2, 8, 8, 4], 4)] {
        let x = half(&random_tensor(&shape, 122));
        let op = Op::new(Upsample3d::new(u));
        check_outputs(
            common::ctx(),
            &format!("upsample x{u} {shape:?}"),
            op,
            &[x],
            1,
            &[],
        );
    }
    let x = half(&random_tensor(&[3, 17, 13, 5], 123));
    check_outputs(common::ctx(), "softmax", Op::new(Softmax), &[x], 1, &[]);
}

#[test]
fn tpv_fusion_gather_and_head_read_f16() {
    use sphere::ops::tpv::TpvFuse;
    let (c, x, y, z) = (7, 9, 6, 5);
    let w = half(&random_tensor(&[3, x, y, z], 130));
    let planes = [
        half(&random_tensor(&[c, x, y], 131)),
        half(&random_tensor(&[c, y, z], 132)),
        half(&random_tensor(&[c, x, z], 133)),
    ];
    let fv = half(&random_tensor(&[c, x, y, z], 134));
    // F_tpv is an output only when kept (the third output, after F_fused and M_sim).
    for (cosine, keep_tpv) in [(true, true), (false, false), (true, false)] {
        let ins = [
            w.clone(),
            planes[0].clone(),
            planes[1].clone(),
            planes[2].clone(),
            fv.clone(),
        ];
        let op = Op::new(TpvFuse { cosine, keep_tpv });
        let outs = check_outputs(
            common::ctx(),
            &format!("tpv cosine={cosine} keep_tpv={keep_tpv}"),
            op,
            &ins,
            2 + keep_tpv as usize,
            &[],
        );
        assert_eq!(outs.len(), 2 + keep_tpv as usize);
    }
    // Gather copies f16 values into f32 rows: exact.
    let idx = HostTensor::u32(&[5], vec![0, 269, 3, 3, 5000]);
    let (got, want) =
        common::run_both_on(common::ctx(), Op::new(GatherColumns), &[fv.clone(), idx]);
    assert_eq!(got, want, "gather of f16 columns");
    // The fused head on an f16 feature grid: labels and logits as the reference's.
    let (op, mut ins) = common::head_case(8, 6, [3.0, 3.0, 1.5]);
    ins[0] = half(&ins[0]);
    check_outputs(common::ctx(), "head on f16 features", op, &ins, 4, &[1]);
}

#[test]
fn lifting_reads_f16_features() {
    let (lift, mut ins) = common::lift_case(5, 140);
    ins[0] = half(&ins[0]);
    let got = check_outputs(
        common::ctx(),
        "lift of f16 features",
        Op::new(lift),
        &ins,
        2,
        &[],
    );
    let fov = got[1].as_u32();
    let seen = fov.iter().filter(|&&v| v == 1).count();
    println!("lift: {seen} of {} voxels in view", fov.len());
    assert!(
        seen > fov.len() / 4 && seen < fov.len(),
        "{seen} voxels in view"
    );
}
