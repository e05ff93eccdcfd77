//! Parity of every kernel with its CPU reference on llvmpipe (or whatever adapter
//! is chosen), on odd and round shapes, with poisoned output buffers.

mod common;

use std::sync::Arc;

use common::{check, ctx, run_both_on};
use sphere::ops::cast::Cast;
use sphere::ops::conv::Conv;
use sphere::ops::elementwise::{BinaryOp, ChannelAffine, UnaryOp};
use sphere::ops::gather::GatherColumns;
use sphere::ops::matmul::Linear;
use sphere::ops::matmul::MatMul;
use sphere::ops::pool::{MaxAxis, MaxPool2d};
use sphere::ops::reduce::{Argmax, LayerNorm, Softmax};
use sphere::ops::upsample::Upsample3d;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, HostTensor};

const ODD: [usize; 3] = [17, 13, 5];

fn scaled(shape: &[usize], seed: u64, scale: f32) -> HostTensor {
    let t = random_tensor(shape, seed);
    HostTensor::f32(shape, t.as_f32().iter().map(|v| v * scale).collect())
}

#[test]
fn unary_ops() {
    for op in [UnaryOp::Relu, UnaryOp::Sigmoid, UnaryOp::Tanh, UnaryOp::Exp] {
        for shape in [&ODD[..], &[4, 64, 64][..]] {
            let x = scaled(shape, 1, 6.0);
            check(&format!("{op:?} {shape:?}"), Op::new(op), &[x]);
        }
    }
    // tanh must saturate, never give NaN from inf/inf.
    let x = HostTensor::f32(&[4], vec![-200.0, -30.0, 30.0, 200.0]);
    let (got, _) = run_both_on(ctx(), Op::new(UnaryOp::Tanh), &[x]);
    assert_eq!(got.as_f32(), &[-1.0, -1.0, 1.0, 1.0]);
}

#[test]
fn binary_ops() {
    for op in [BinaryOp::Add, BinaryOp::Mul] {
        for shape in [&ODD[..], &[8, 32, 32][..]] {
            check(
                &format!("{op:?} {shape:?}"),
                Op::new(op),
                &[random_tensor(shape, 2), random_tensor(shape, 3)],
            );
        }
    }
}

#[test]
fn channel_affine() {
    for (shape, relu) in [(&ODD[..], false), (&[16, 8, 8, 4][..], true)] {
        let c = shape[0];
        let op = Op::new(ChannelAffine {
            scale: random_values(c, 4),
            shift: random_values(c, 5),
            relu,
        });
        check(
            &format!("affine {shape:?} relu={relu}"),
            op,
            &[random_tensor(shape, 6)],
        );
    }
}

#[test]
fn matmul_odd_and_round() {
    for (m, k, n) in [
        (17, 13, 5),
        (1, 1, 1),
        (33, 64, 20),
        (64, 64, 64),
        (5, 7, 128),
    ] {
        let a = random_tensor(&[m, k], 7);
        let b = random_tensor(&[k, n], 8);
        check(&format!("matmul {m}x{k}x{n}"), Op::new(MatMul), &[a, b]);
    }
}

#[test]
fn linear_with_bias_and_relu() {
    for (m, i, o, relu) in [(17, 13, 5, false), (32, 16, 11, true), (64, 128, 20, false)] {
        let op = Op::new(Linear {
            weight: Arc::new(random_tensor(&[o, i], 9)),
            bias: Some(random_values(o, 10)),
            relu,
        });
        check(
            &format!("linear {m}x{i}->{o} relu={relu}"),
            op,
            &[random_tensor(&[m, i], 11)],
        );
    }
}

#[test]
fn conv2d_any_kernel_stride_padding() {
    // (ic, oc, h, w, k, stride, pad)
    for (ic, oc, h, w, k, s, p) in [
        (3, 8, 37, 53, 7, 2, 3),  // the ResNet stem
        (3, 20, 12, 40, 7, 2, 3), // the stem on rows of 20 outputs (vec4 stores), 2 blocks
        (2, 5, 9, 15, 7, 2, 0),   // width 7, stride 2, no padding
        (5, 7, 17, 13, 1, 1, 0),  // 1x1
        (6, 5, 17, 13, 3, 1, 1),
        (4, 9, 16, 16, 3, 2, 1), // stride 2, aligned rows (vec4 inputs and outputs)
        (5, 18, 13, 24, 3, 2, 1), // stride 2, aligned, 2 channel blocks
        (6, 7, 9, 14, 3, 2, 1),  // stride 2, unaligned
        (3, 5, 8, 12, 3, 2, 0),  // stride 2, no padding
        (16, 16, 24, 77, 3, 1, 1),
        (3, 4, 9, 11, 5, 3, 0),
        (120, 3, 5, 8, 3, 1, 1), // 2 input-channel chunks of the tiled kernel, aligned rows
        (7, 18, 6, 9, 3, 1, 0),  // width 3, stride 1, no padding; 2 channel blocks
        (8, 33, 4, 12, 1, 1, 0), // 1x1 on 48 positions (vec4 rows), 3 channel blocks
    ] {
        let conv = Conv::new(
            random_tensor(&[oc, ic, k, k], 12),
            Some(random_values(oc, 13)),
            s,
            p,
        )
        .relu(oc % 2 == 1);
        common::check_variants(
            &format!("conv2d {ic}->{oc} {h}x{w} k{k} s{s} p{p}"),
            Op::new(conv),
            &[random_tensor(&[ic, h, w], 14)],
        );
    }
}

#[test]
fn conv3d_3x3x3_and_1x1x1() {
    for (ic, oc, dims, k, s, p) in [
        (5, 7, [17, 13, 5], 3, 1, 1),
        (8, 8, [16, 16, 8], 3, 1, 1),
        (6, 5, [17, 13, 5], 3, 2, 1),
        (8, 16, [16, 16, 4], 3, 2, 1),
        (6, 17, [6, 5, 16], 3, 2, 1), // stride 2, aligned rows
        (9, 3, [17, 13, 5], 1, 1, 0),
        (16, 16, [8, 8, 8], 1, 2, 0), // the FPN3D stride-2 shortcut
        (40, 19, [5, 6, 8], 3, 1, 1), // 2 input-channel chunks x 2 channel blocks, aligned
        (3, 17, [4, 5, 3], 3, 1, 0),  // no padding
    ] {
        let conv = Conv::new(
            random_tensor(&[oc, ic, k, k, k], 15),
            Some(random_values(oc, 16)),
            s,
            p,
        )
        .relu(true);
        common::check_variants(
            &format!("conv3d {ic}->{oc} {dims:?} k{k} s{s} p{p}"),
            Op::new(conv),
            &[random_tensor(&[ic, dims[0], dims[1], dims[2]], 17)],
        );
    }
}

#[test]
fn conv3d_residual_epilogue() {
    let (c, d) = (6, [9, 7, 5]);
    let conv = Conv::new(
        random_tensor(&[c, c, 3, 3, 3], 18),
        Some(random_values(c, 19)),
        1,
        1,
    )
    .relu(true)
    .with_residual(true);
    let x = random_tensor(&[c, d[0], d[1], d[2]], 20);
    let r = random_tensor(&[c, d[0], d[1], d[2]], 21);
    common::check_variants("conv3d residual", Op::new(conv.clone()), &[x, r]);
    // Rows of 8: the vec4 loads of the output and the residual.
    let d = [3, 5, 8];
    let x = random_tensor(&[c, d[0], d[1], d[2]], 22);
    let r = random_tensor(&[c, d[0], d[1], d[2]], 23);
    common::check_variants("conv3d residual, vec4 rows", Op::new(conv), &[x, r]);
}

#[test]
fn maxpool2d_3x3_stride2_pad1() {
    for shape in [[5, 17, 13], [8, 32, 32], [3, 185, 610]] {
        let op = Op::new(MaxPool2d {
            kernel: 3,
            stride: 2,
            padding: 1,
        });
        check(
            &format!("maxpool {shape:?}"),
            op,
            &[random_tensor(&shape, 22)],
        );
    }
}

#[test]
fn max_over_each_axis() {
    for axis in 1..4 {
        for shape in [[5, 17, 13, 5], [8, 16, 16, 4]] {
            check(
                &format!("max axis {axis} {shape:?}"),
                Op::new(MaxAxis { axis }),
                &[random_tensor(&shape, 23)],
            );
        }
    }
}

#[test]
fn trilinear_upsample() {
    for (shape, u) in [([3, 17, 13, 5], 2), ([2, 8, 8, 4], 4), ([1, 5, 3, 1], 3)] {
        check(
            &format!("upsample x{u} {shape:?}"),
            Op::new(Upsample3d::new(u)),
            &[random_tensor(&shape, 24)],
        );
        // y = up(x) + r, the voxel branch's top-down sum.
        let [c, x, y, z] = shape;
        check(
            &format!("upsample x{u} {shape:?} adding a residual"),
            Op::new(Upsample3d::adding(u)),
            &[
                random_tensor(&shape, 25),
                random_tensor(&[c, x * u, y * u, z * u], 26),
            ],
        );
    }
}

#[test]
fn trilinear_matches_pytorch_by_hand() {
    // F.interpolate(x, scale_factor=2, mode="trilinear", align_corners=False) of a
    // [1,1,2,1,1] ramp [0, 1] along x gives [0, 0.25, 0.75, 1] (then repeated in y, z).
    let x = HostTensor::f32(&[1, 2, 1, 1], vec![0.0, 1.0]);
    let (got, want) = run_both_on(ctx(), Op::new(Upsample3d::new(2)), &[x]);
    let expect = [
        0.0, 0.0, 0.0, 0.0, 0.25, 0.25, 0.25, 0.25, 0.75, 0.75, 0.75, 0.75, 1.0, 1.0, 1.0, 1.0,
    ];
    assert_eq!(want.as_f32(), &expect);
    assert_eq!(got.as_f32(), &expect);
}

#[test]
fn layernorm_over_channels() {
    for shape in [[17, 13, 5], [32, 16, 16]] {
        let c = shape[0];
        let op = Op::new(LayerNorm {
            weight: random_values(c, 25),
            bias: random_values(c, 26),
            eps: 1e-5,
        });
        check(
            &format!("layernorm {shape:?}"),
            op,
            &[random_tensor(&shape, 27)],
        );
    }
}

#[test]
fn softmax_over_channels() {
    for shape in [[17, 13, 5], [3, 32, 32]] {
        check(
            &format!("softmax {shape:?}"),
            Op::new(Softmax),
            &[scaled(&shape, 28, 20.0)],
        );
    }
}

#[test]
fn argmax_over_channels_ties_to_lower() {
    for shape in [[17, 13, 5], [20, 16, 16]] {
        let (got, want) = run_both_on(ctx(), Op::new(Argmax), &[random_tensor(&shape, 29)]);
        assert_eq!(got, want, "argmax {shape:?}");
    }
    // Ties: channels 1 and 3 hold the same maximum -> 1.
    let x = HostTensor::f32(&[4, 2], vec![0.0, 5.0, 2.0, 5.0, 1.0, 5.0, 2.0, 5.0]);
    let (got, want) = run_both_on(ctx(), Op::new(Argmax), &[x]);
    assert_eq!(want.as_u32(), &[1, 0]);
    assert_eq!(got.as_u32(), &[1, 0]);
}

#[test]
fn gather_columns_transposed() {
    let x = random_tensor(&[7, 17, 13, 5], 30);
    let idx = HostTensor::u32(&[6], vec![0, 1104, 3, 3, 1, 5000]); // 5000 is out of range -> 0
    let (got, want) = run_both_on(ctx(), Op::new(GatherColumns), &[x.clone(), idx]);
    assert_eq!(got, want);
    assert_eq!(got.shape, vec![6, 7]);
    assert_eq!(got.as_f32()[7], x.as_f32()[1104]);
    assert!(got.as_f32()[35..].iter().all(|&v| v == 0.0));
}

#[test]
fn cast_f32_f16_round_trip() {
    for n in [17usize * 13 * 5, 64] {
        let x = scaled(&[n], 31, 100.0);
        let (half, half_ref) = run_both_on(
            ctx(),
            Op::new(Cast { to: DType::F16 }),
            std::slice::from_ref(&x),
        );
        assert_eq!(half, half_ref, "f32 -> f16 of {n} values");
        let (back, back_ref) = run_both_on(ctx(), Op::new(Cast { to: DType::F32 }), &[half]);
        assert_eq!(back, back_ref);
        common::assert_close("f16 round trip", &back, &x, 0.0, 1e-3);
    }
}

#[test]
fn pointwise_conv_as_gemm() {
    // 1x1, stride 1, IC and positions multiples of 4: the GEMM path (shaders/pointwise.wgsl)
    // without subgroups, conv_tiled.wgsl's main_k1 with them; odd output channel counts
    // included; with bias, ReLU and a residual.
    for (ic, oc, dims, relu, residual) in [
        (8, 12, vec![16, 20], true, false),
        (16, 13, vec![7, 8, 4], false, true),
        (128, 17, vec![4, 12], true, true),
        (4, 1, vec![1, 4], false, false),
    ] {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(1, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let mut yshape = vec![oc];
        yshape.extend(&dims);
        let conv = Conv::new(
            random_tensor(&wshape, 40),
            Some(random_values(oc, 41)),
            1,
            0,
        )
        .relu(relu)
        .with_residual(residual);
        let mut ins = vec![random_tensor(&xshape, 42)];
        if residual {
            ins.push(random_tensor(&yshape, 43));
        }
        assert_eq!(
            common::dispatches(common::plain_ctx(), Op::new(conv.clone()), &ins),
            1
        );
        common::check_variants(
            &format!("pointwise {ic}->{oc} {dims:?} relu={relu} residual={residual}"),
            Op::new(conv),
            &ins,
        );
    }
}

/// 1x1 convolutions on subgroups stage their input in the scratch texture
/// (conv_stage.wgsl) and multiply it in ranges of positions: stride 1 (flattened,
/// position counts a multiple of 4 or not) and stride 2 in 2D and 3D, with residual and
/// ReLU, staged in ranges of 5 columns (the last one shorter) and in one range, against
/// the CPU reference, for f32 and f16 outputs.
#[test]
fn staged_pointwise_conv_in_ranges_of_positions() {
    use sphere::DType;
    for (ic, oc, dims, stride, residual) in [
        (12, 20, vec![7, 9], 1, true),
        (8, 33, vec![9, 13], 2, false),
        (5, 17, vec![5, 7, 11], 2, true),
        // Strided with odd rows: 4 x 7 = 28 outputs run flattened (whole vec4s),
        // 3 x 13 = 39 row by row.
        (6, 18, vec![7, 13], 2, true),
        (9, 16, vec![5, 25], 2, true),
        (64, 16, vec![3, 5, 7], 1, false),
        // Stride 1 on 60 and 48 positions: every column one aligned vec4 of the input
        // (conv_stage.wgsl ALIGNED_ROWS).
        (10, 20, vec![6, 10], 1, true),
        (7, 16, vec![2, 3, 8], 1, false),
        // Over the uniform array's 1024 channels: two chunks, the second adding onto
        // the output (63 positions: each channel's row starts elsewhere in a vec4).
        (1100, 20, vec![7, 9], 1, true),
    ] {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(1, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        let out: Vec<usize> = dims.iter().map(|d| (d - 1) / stride + 1).collect();
        let mut yshape = vec![oc];
        yshape.extend(&out);
        let mut ins = vec![random_tensor(&xshape, 50)];
        if residual {
            ins.push(random_tensor(&yshape, 51));
        }
        // Output columns: 4 outputs of one row each. Stride 1 runs on the positions
        // flattened into one row, and so does a strided conv whose rows are no
        // multiple of 4 but whose positions are.
        let (n, last) = (out.iter().product::<usize>(), out[out.len() - 1]);
        let flat = stride == 1 || (!last.is_multiple_of(4) && n.is_multiple_of(4));
        let columns = if flat {
            n.div_ceil(4)
        } else {
            n / last * last.div_ceil(4)
        };
        for (texels, dtype) in [
            (ic * 5, DType::F32),
            (usize::MAX, DType::F32),
            (ic * 5, DType::F16),
        ] {
            let conv = Conv::new(
                random_tensor(&wshape, 52),
                Some(random_values(oc, 53)),
                stride,
                0,
            )
            .relu(true)
            .with_residual(residual)
            .stage_texels(texels)
            .storing(dtype);
            let label =
                format!("staged 1x1 {ic}->{oc} {dims:?} stride {stride} {texels} texels {dtype:?}");
            if texels != usize::MAX {
                // A stage and at least one product launch a range.
                let ranges = columns.div_ceil(5);
                let n = common::dispatches(common::ctx(), Op::new(conv.clone()), &ins);
                assert!(
                    n >= 2 * ranges,
                    "{label}: {n} dispatches for {ranges} ranges"
                );
            }
            common::check_any_dtype(&label, Op::new(conv), &ins);
        }
    }
}

/// The windowed convolutions on subgroups stage their input in the scratch texture:
/// the planes as they lie where rows are read as aligned vec4s (stage_rows.wgsl,
/// conv_tiled `TEX_PLAIN`), else by (row, kernel tap, 4 outputs) (conv_stage.wgsl
/// `main_taps`, `TEX_TAPS`). Every entry point (width 3 stride 1 on aligned and
/// unaligned rows, width 3 stride 2 aligned and not, the width-7 stem, any other
/// window), staged both ways, in chunks of 2 or 3 channels (the last one shorter) in
/// f32, in one chunk for an f16 output (whose partial sums may not take more chunks
/// than the weights do), against the CPU reference.
#[test]
fn staged_windowed_convs_in_channel_chunks() {
    use sphere::DType;
    // (ic, oc, input dims, kernel, stride, padding)
    for (ic, oc, dims, k, stride, pad) in [
        (7, 20, vec![5, 6, 8], 3, 1, 1),
        (5, 17, vec![4, 5, 7], 3, 1, 1),
        (7, 16, vec![5, 6, 16], 3, 2, 1),
        (5, 9, vec![5, 7, 11], 3, 2, 1),
        (3, 18, vec![19, 26], 7, 2, 3),
        (6, 11, vec![13, 10], 5, 2, 2),
    ] {
        let mut wshape = vec![oc, ic];
        wshape.extend(std::iter::repeat_n(k, dims.len()));
        let mut xshape = vec![ic];
        xshape.extend(&dims);
        // Texels a staged channel takes: as it lies, or by (row, tap, 4 outputs).
        let n = dims.len();
        let ow = (dims[n - 1] + 2 * pad - k) / stride + 1;
        let rows: usize = dims[..n - 1].iter().product();
        let per_channel = |taps| {
            if taps {
                rows * k * ow.div_ceil(4)
            } else {
                (rows * dims[n - 1]).div_ceil(4)
            }
        };
        let x = random_tensor(&xshape, 60);
        let runs = [(2, DType::F32), (3, DType::F32), (ic, DType::F16)];
        for ((chunk, dtype), taps) in runs.into_iter().flat_map(|r| [(r, true), (r, false)]) {
            let conv = Conv::new(
                random_tensor(&wshape, 61),
                Some(random_values(oc, 62)),
                stride,
                pad,
            )
            .relu(true)
            .winograd(false)
            .stage_texels(chunk * per_channel(taps))
            .staging_by_taps(Some(taps))
            .storing(dtype);
            let label = format!(
                "staged k{k} s{stride} {ic}->{oc} {dims:?}, {chunk} channels a chunk \
                 {dtype:?}, by taps {taps}"
            );
            // A staging and at least one product launch a chunk.
            let launches = ic.div_ceil(chunk) * 2;
            let n = common::dispatches(
                common::ctx(),
                Op::new(conv.clone()),
                std::slice::from_ref(&x),
            );
            assert!(
                n >= launches,
                "{label}: {n} dispatches, {launches} expected"
            );
            common::check_any_dtype(&label, Op::new(conv), std::slice::from_ref(&x));
        }
    }
}

/// Top-K (SPEC §4.4 anchors) with exact ties: scores quantized to a few levels, so that
/// long runs of equal scores straddle the K-th place, plus -0 / +0 and negatives. The
/// GPU indices equal the reference's, and both equal an independent sort by (descending
/// score, ascending index).
#[test]
fn topk_breaks_exact_ties_by_the_lower_index() {
    use sphere::ops::topk::TopK;
    for (n, levels, k) in [
        (17 * 13 * 5, 7, 300),
        (4096, 3, 1),
        (4096, 3, 1500),
        (4096, 2, 4096),
        (1000, 1, 37),
        (2 * 256 + 3, 5, 256),
    ] {
        let r = random_values(n, n as u64 + levels as u64);
        let mut s: Vec<f32> = r
            .iter()
            .map(|v| ((v * 0.5 + 0.5) * levels as f32).floor() - 1.0)
            .collect();
        // Signed zeros are one score.
        for i in (0..n).step_by(11) {
            if s[i] == 0.0 {
                s[i] = if i % 2 == 0 { -0.0 } else { 0.0 };
            }
        }
        let scores = HostTensor::f32(&[n], s.clone());
        let mut want: Vec<u32> = (0..n as u32).collect();
        want.sort_by(|&a, &b| {
            s[b as usize]
                .partial_cmp(&s[a as usize])
                .unwrap()
                .then(a.cmp(&b))
        });
        want.truncate(k);
        let kth = s[*want.last().unwrap() as usize];
        let ties = s.iter().filter(|&&v| v == kth).count();
        let (got, reference) = run_both_on(ctx(), Op::new(TopK { k }), &[scores]);
        assert_eq!(reference.as_u32(), &want[..], "reference, n {n} k {k}");
        assert_eq!(got.as_u32(), &want[..], "gpu, n {n} k {k}");
        println!("top-{k} of {n} with {levels} levels: {ties} scores tie with the K-th, equal");
    }
}
