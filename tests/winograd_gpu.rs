//! The GPU Winograd convolutions (src/ops/conv/winograd_gpu.rs) against the direct CPU
//! reference, on both kernel families (subgroups, portable): F(4,4,2) 3D and F(4x4) 2D
//! tiles on odd and round shapes, padding 0 and 1, residuals, several blocks of tiles
//! (blocks that end inside a row of tiles, a partial last one), input and output
//! channels split over bindings, 3D rows read as vec4s, input-channel chunks of the
//! subgroup GEMM, f16 storage.

mod common;

use std::sync::Arc;

use sphere::ops::conv::Conv;
use sphere::ops::winograd;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, GpuContext, HostTensor};

/// SPEC §9's f32 tolerance scale; the measured error is printed (a few 1e-6 of the
/// output's magnitude, the rounding of F(4, 3)'s points ±2).
const RTOL: f32 = 5e-5;

fn conv(ic: usize, oc: usize, k: &[usize], pad: usize, seed: u64) -> Conv {
    let mut w = vec![oc, ic];
    w.extend_from_slice(k);
    // Winograd at any channel count (the default starts at 64, where it pays).
    Conv::new(
        random_tensor(&w, seed),
        Some(random_values(oc, seed + 1)),
        1,
        pad,
    )
    .winograd_min_channels(1)
}

fn input(c: usize, dims: &[usize], seed: u64) -> HostTensor {
    let mut s = vec![c];
    s.extend_from_slice(dims);
    random_tensor(&s, seed)
}

/// Checks `op` on `ctx` against the reference and that it ran the Winograd kernels.
fn check_on(ctx: &Arc<GpuContext>, label: &str, op: &Conv, ins: &[HostTensor]) -> f32 {
    assert!(
        op.gpu_winograd(&ins[0].shape).is_some(),
        "{label}: not a Winograd conv"
    );
    let (got, want) = common::run_both_on(ctx, Op::new(op.clone()), ins);
    common::assert_close(label, &got, &want, 1e-5, RTOL)
}

fn check_both(label: &str, op: &Conv, ins: &[HostTensor]) {
    check_on(common::ctx(), label, op, ins);
    check_on(common::plain_ctx(), &format!("{label} (portable)"), op, ins);
}

#[test]
fn winograd_3d_matches_the_direct_reference() {
    // (ic, oc, dims, pad): odd dims (partial tiles on every axis), round ones, no padding,
    // 40 channels (several (ξ, channel block) pairs a launch), an axis shorter than a
    // tile; last axes of 8, 16 and 24 read as vec4 rows (ROWS: with 16 and 24 the rows'
    // neighbours are inside the input).
    for (i, (ic, oc, dims, pad)) in [
        (5, 7, [17, 13, 5], 1),
        (8, 16, [16, 16, 8], 1),
        (3, 17, [4, 5, 3], 0),
        (40, 19, [5, 6, 8], 1),
        (16, 33, [9, 3, 2], 1),
        (6, 5, [7, 5, 16], 1),
        (9, 11, [5, 9, 24], 1),
    ]
    .into_iter()
    .enumerate()
    {
        let op = conv(ic, oc, &[3, 3, 3], pad, 10 + i as u64).relu(i % 2 == 0);
        let x = input(ic, &dims, 20 + i as u64);
        let plan = op.gpu_winograd(&x.shape).unwrap();
        assert_eq!(plan.rows, pad == 1 && dims[2] % 8 == 0, "{dims:?}");
        // Output rows of a multiple of 8 are stored as vec4s (OUT4).
        assert_eq!(plan.out4, (dims[2] + 2 * pad - 2) % 8 == 0, "{dims:?}");
        check_both(&format!("3d {ic}->{oc} {dims:?} p{pad}"), &op, &[x]);
    }
    // A 1 x 3 x 3 kernel on a 3D input: the 2D tiles (1 x F(4x4)) over every depth.
    let op = conv(7, 6, &[1, 3, 3], 1, 27);
    let x = input(7, &[3, 9, 10], 28);
    assert_eq!(op.gpu_winograd(&x.shape).unwrap().n_xi, 36);
    check_both("3d k1x3x3", &op, &[x]);
}

#[test]
fn winograd_2d_and_one_tap_axes() {
    for (i, (ic, oc, dims, pad)) in [
        (6, 5, [17, 13], 1),
        (16, 16, [24, 77], 1),
        (120, 3, [5, 8], 1),
        (7, 18, [6, 9], 0),
        // Over 1024 input channels: the weights of a (ξ, 16 channels) pair overflow the
        // subgroup GEMM's uniform array, so the portable GEMM runs even with subgroups.
        (1030, 3, [5, 6], 1),
    ]
    .into_iter()
    .enumerate()
    {
        let op = conv(ic, oc, &[3, 3], pad, 30 + i as u64).relu(i % 2 == 1);
        let x = input(ic, &dims, 40 + i as u64);
        check_both(&format!("2d {ic}->{oc} {dims:?} p{pad}"), &op, &[x]);
    }
    // A 3D kernel with a 1-tap middle axis: the cpu backend's Winograd only; the GPU
    // runs the direct kernels.
    let op = conv(6, 9, &[3, 1, 3], 1, 50);
    let x = input(6, &[9, 5, 7], 51);
    assert!(op.gpu_winograd(&x.shape).is_none());
    assert!(op.scratch_shapes(&x.shape).is_empty());
    common::check("3d k3x1x3 (direct)", Op::new(op), &[x]);
}

/// A residual block `y = relu(conv2(conv1(x)) + x)` whose x dies at conv2: the
/// planner stores y over x (one buffer), the output transform reads the residual
/// from y itself. The same values as the cpu backend's run (separate buffers) and the
/// GPU run of a graph that still reads x afterwards (no aliasing), on both kernel
/// families, with scalar and vec4 (OUT4) rows, in several blocks, in f32 and f16.
#[test]
fn winograd_output_written_over_its_residual() {
    use sphere::graph::cpu::CpuExecutor;
    use sphere::graph::gpu::GpuExecutor;
    use sphere::ops::upsample::Upsample3d;
    let c = 12;
    for (dims, dtype) in [
        ([13, 11, 7], DType::F32),
        ([13, 11, 8], DType::F32),
        ([9, 6, 8], DType::F16),
    ] {
        let block = 144 * c * 4 * 8; // 8 tiles a block: several blocks
        let conv1 = conv(c, c, &[3, 3, 3], 1, 70).relu(true).storing(dtype);
        let conv2 = conv(c, c, &[3, 3, 3], 1, 71)
            .relu(true)
            .with_residual(true)
            .winograd_block_bytes(block)
            .storing(dtype);
        let x_value = input(c, &dims, 72);
        let x_value = if dtype == DType::F16 {
            half(&x_value)
        } else {
            x_value
        };
        let graph = |keep_x: bool| {
            let mut g = sphere::Graph::new();
            let x = g.input("x", &x_value.shape, dtype);
            let h = g.add("conv1", Op::new(conv1.clone()), &[x]).unwrap();
            let y = g.add("conv2", Op::new(conv2.clone()), &[h, x]).unwrap();
            g.output(y);
            if keep_x {
                // A later reader of x, which conv2 must then not overwrite: an upsample
                // by 1 (a copy).
                let later = g.add("later", Op::new(Upsample3d::new(1)), &[x]).unwrap();
                g.output(later);
            }
            (g, x)
        };
        let (g, x) = graph(false);
        let want = CpuExecutor::new(g.clone())
            .unwrap()
            .run(&[(x, &x_value)])
            .unwrap();
        for ctx in [common::ctx(), common::plain_ctx()] {
            let mut e = GpuExecutor::new(ctx, g.clone()).unwrap();
            let plan = e.memory_plan();
            let (xv, yv) = (x, g.outputs[0]);
            assert_eq!(plan.slot(xv, 0), plan.slot(yv, 0), "{dims:?}: y over x");
            let got = e.run(&[(x, &x_value)]).unwrap();
            let label = format!("in place {dims:?} {dtype:?}");
            // f16: two convs of f16 storage and f16 transformed weights on the GPU
            // against the cpu backend's f32 weights.
            let rtol = if dtype == DType::F16 { 1.6e-2 } else { RTOL };
            common::assert_close(&label, &cast(&got[0]), &cast(&want[0]), 1e-5, rtol);

            let (g2, x2) = graph(true);
            let mut e2 = GpuExecutor::new(ctx, g2.clone()).unwrap();
            let plan = e2.memory_plan();
            assert_ne!(plan.slot(x2, 0), plan.slot(g2.outputs[0], 0));
            let got2 = e2.run(&[(x2, &x_value)]).unwrap();
            assert_eq!(
                got2[0], got[0],
                "{label}: the same bytes as without aliasing"
            );
            assert_eq!(cast(&got2[1]), cast(&x_value), "{label}: x intact");
        }
    }
}

#[test]
fn winograd_residual_and_many_blocks() {
    let c = 12;
    // Rows of 7 outputs store scalars, rows of 8 vec4s (OUT4); 48 tiles either way.
    for (dims, out4) in [([13, 11, 7], false), ([13, 11, 8], true)] {
        let x = input(c, &dims, 60);
        let r = input(c, &dims, 61);
        let op = conv(c, c, &[3, 3, 3], 1, 62).relu(true).with_residual(true);
        check_both("3d residual", &op, &[x.clone(), r.clone()]);
        // Blocks of 8 tiles: 4 x 3 x 4 = 48 tiles in 6 blocks.
        let small = op.clone().winograd_block_bytes(144 * c * 4 * 8);
        let plan = small.gpu_winograd(&x.shape).unwrap();
        assert_eq!((plan.block, plan.blocks(), plan.out4), (8, 6, out4));
        check_both("3d residual, 6 blocks", &small, &[x.clone(), r.clone()]);
    }
    // 2D, 48 tiles (6 x 8): blocks of 12 end inside a row of tiles; blocks of 20 leave
    // a partial last one.
    let x2 = input(9, &[21, 30], 63);
    let op2 = conv(9, 10, &[3, 3], 1, 64).winograd_block_bytes(36 * 10 * 4 * 12);
    let plan = op2.gpu_winograd(&x2.shape).unwrap();
    assert_eq!((plan.n_tiles, plan.block, plan.blocks()), (48, 12, 4));
    let op3 = conv(9, 10, &[3, 3], 1, 64).winograd_block_bytes(36 * 10 * 4 * 20);
    assert_eq!(op3.gpu_winograd(&x2.shape).unwrap().blocks(), 3);
    check_both("2d, 4 blocks", &op2, std::slice::from_ref(&x2));
    check_both("2d, 3 blocks, the last partial", &op3, &[x2]);
}

#[test]
fn winograd_with_split_tensors() {
    // 2D: 48 channels of 24 x 24 f32 (2304 bytes): 64 KiB bindings hold 28 channels,
    // so input, output and residual come in 2 parts; blocks of 8 tiles (55 KiB of V).
    // 3D: 12 channels of 10 x 12 x 8 (3840 bytes) in 32 KiB bindings, blocks of 4 tiles.
    let cases = [
        (48, vec![24, 24], vec![3, 3], 65536),
        (12, vec![10, 12, 8], vec![3, 3, 3], 32768),
    ];
    for (i, (c, dims, k, binding)) in cases.into_iter().enumerate() {
        let x = input(c, &dims, 70 + i as u64);
        let r = input(c, &dims, 72 + i as u64);
        let op = conv(c, c, &k, 1, 74 + i as u64)
            .relu(true)
            .with_residual(true)
            .winograd_block_bytes(binding as usize);
        for no_subgroups in [false, true] {
            let ctx = common::small_binding_ctx_with(binding, no_subgroups);
            check_on(
                &ctx,
                &format!("{dims:?} split parts (no subgroups: {no_subgroups})"),
                &op,
                &[x.clone(), r.clone()],
            );
        }
    }
    // Blocks larger than a binding run: V and M live in the scratch textures, which no
    // storage-binding limit bounds (a block's V and M are 243 KiB, bindings 32 KiB).
    let (c, dims) = (12, [10, 12, 8]);
    let op = conv(c, c, &[3, 3, 3], 1, 76);
    let plan = op.gpu_winograd(&[c, dims[0], dims[1], dims[2]]).unwrap();
    assert!(plan.blocks() == 1 && plan.block * plan.n_xi * c * 4 > 32768);
    check_on(
        &common::small_binding_ctx(32768),
        "a block larger than a binding",
        &op,
        &[input(c, &dims, 77)],
    );
}

fn half(t: &HostTensor) -> HostTensor {
    sphere::ops::cast::cast_cpu(t, DType::F16)
}

/// f16 storage: f16 input, residual and output, and f16 transformed weights (half the
/// device bytes); the transforms and products in f32. Within one f16 step of a CPU
/// Winograd convolution on the same f16-rounded transformed weights, and within
/// 1.2e-2 of the output's scale of the direct f32 reference (measured: 4.9e-3 and
/// 8.3e-3; F(4, 3)'s transforms, with coefficients up to 8, amplify the weights'
/// rounding).
#[test]
fn winograd_with_f16_storage() {
    // [9, 7, 6]: tiles one by one; [5, 6, 16]: whole rows as vec4s (ROWS) of f16;
    // 40 input channels: several input channels a GEMM step and a second launch.
    for (i, (ic, dims)) in [(10, [9, 7, 6]), (10, [5, 6, 16]), (40, [3, 5, 9])]
        .into_iter()
        .enumerate()
    {
        check_f16(ic, 14, dims, 80 + 3 * i as u64);
    }
}

fn check_f16(ic: usize, oc: usize, dims: [usize; 3], seed: u64) {
    let x = half(&input(ic, &dims, seed));
    let r = half(&input(oc, &dims, seed + 1));
    let op = conv(ic, oc, &[3, 3, 3], 1, seed + 2)
        .relu(true)
        .with_residual(true)
        .storing(DType::F16);
    let plan = op.gpu_winograd(&x.shape).unwrap();
    assert_eq!(plan.rows, dims[2] == 16);
    // The reference: the CPU Winograd convolution on the f16-rounded weights.
    let g = op.geom(&x.shape).unwrap();
    let w = op.weight.as_f32();
    let u: Vec<f32> = winograd::transform_weights(w, g.oc, g.ic, g.k, &plan.axes)
        .iter()
        .map(|&v| half::f16::from_f32(v).to_f32())
        .collect();
    let rounded = cast(&half(&winograd::conv(
        &op,
        plan.axes,
        &u,
        &cast(&x),
        Some(&cast(&r)),
    )));
    for ctx in [common::ctx(), common::plain_ctx()] {
        let (got, direct) = common::run_both_on(ctx, Op::new(op.clone()), &[x.clone(), r.clone()]);
        assert_eq!(got.dtype(), DType::F16);
        let (g, w) = (cast(&got).as_f32().to_vec(), rounded.as_f32().to_vec());
        let max = w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let mut differ = 0;
        for (a, b) in g.iter().zip(&w) {
            let step = (b.abs() * 2f32.powi(-10)).max(2f32.powi(-24));
            assert!((a - b).abs() <= step + RTOL * max, "{a} vs {b}");
            differ += (a != b) as usize;
        }
        println!(
            "f16 winograd {dims:?}: {differ} of {} differ by one step",
            w.len()
        );
        assert!(differ * 20 < w.len(), "{differ} of {} differ", w.len());
        common::assert_close(
            &format!("f16 winograd {dims:?} against the f32 direct reference"),
            &cast(&got),
            &cast(&direct),
            1e-3,
            1.2e-2,
        );
    }
}

fn cast(t: &HostTensor) -> HostTensor {
    sphere::ops::cast::cast_cpu(t, DType::F32)
}

/// Winograd off: the same convolution runs the direct kernels (no scratch outputs).
#[test]
fn winograd_can_be_turned_off() {
    let op = conv(5, 7, &[3, 3, 3], 1, 90);
    let x = input(5, &[9, 7, 5], 91);
    assert!(op.gpu_winograd(&x.shape).is_some());
    let off = op.clone().winograd(false);
    assert!(off.gpu_winograd(&x.shape).is_none());
    assert!(off.scratch_shapes(&x.shape).is_empty());
    // Strided and 1x1 convolutions never take the Winograd path, nor by default do
    // convolutions of fewer than 32 channels.
    let strided =
        Conv::new(random_tensor(&[7, 5, 3, 3, 3], 92), None, 2, 1).winograd_min_channels(1);
    assert!(strided.gpu_winograd(&x.shape).is_none());
    // Blocks of at most 16 MiB of V or M (128 channels: 73,728 bytes a tile), or the
    // op's own bound.
    let big = Conv::new(random_tensor(&[128, 128, 3, 3, 3], 95), None, 1, 1);
    let shape = [128, 64, 64, 16];
    let block = |c: Conv| c.gpu_winograd(&shape).unwrap().block;
    assert_eq!(block(big.clone()), 224);
    assert_eq!(block(big.clone().winograd_block_bytes(1 << 20)), 12);
    assert_eq!(block(big.winograd_block_bytes(64 << 20)), 908);
    let w = |ic, oc| Conv::new(random_tensor(&[oc, ic, 3, 3, 3], 93), None, 1, 1);
    let x32 = [32, 4, 4, 4];
    assert!(w(32, 32).gpu_winograd(&x32).is_some());
    assert!(w(32, 31).gpu_winograd(&x32).is_none());
    assert!(w(31, 32).gpu_winograd(&[31, 4, 4, 4]).is_none());
    let (a, _) = common::run_both_on(common::ctx(), Op::new(op), std::slice::from_ref(&x));
    let (b, _) = common::run_both_on(common::ctx(), Op::new(off), &[x]);
    common::assert_close("winograd vs direct", &a, &b, 1e-5, RTOL);
}
