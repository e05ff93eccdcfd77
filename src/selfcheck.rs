//! A small graph touching every operator family, with deterministic inputs: `sphere
//! info` runs it on the chosen backend (and on the CPU for comparison), and the tests
//! run it on both backends and twice for determinism.

use std::sync::Arc;

use crate::graph::{Graph, GraphError, ValueId};
use crate::ops::conv::Conv;
use crate::ops::elementwise::{BinaryOp, ChannelAffine, UnaryOp};
use crate::ops::gather::GatherColumns;
use crate::ops::head::HeadSplat;
use crate::ops::matmul::Linear;
use crate::ops::pool::MaxAxis;
use crate::ops::pool::MaxPool2d;
use crate::ops::reduce::LayerNorm;
use crate::ops::reduce::{Argmax, Softmax};
use crate::ops::upsample::Upsample3d;
use crate::tensor::{DType, HostTensor};

/// Deterministic pseudo-random values in [-1, 1) (SplitMix64).
pub fn random_values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

pub fn random_tensor(shape: &[usize], seed: u64) -> HostTensor {
    HostTensor::f32(shape, random_values(shape.iter().product(), seed))
}

/// A fused voxel head (20 classes, SH degree 1) with random weights, and its random
/// inputs `[F_fused [c, dims], Gaussians [k, 11], F_exp [k, 80]]`, for tests and
/// benchmarks: Gaussian means `centre + spread * r` per axis (`r` in -1..1), scales
/// 0.2..1, unit quaternions, opacities 0.1..0.9. Both outputs' logits are kept.
pub fn random_head(
    c: usize,
    dims: [usize; 3],
    k: usize,
    [centre, spread]: [[f32; 3]; 2],
    upsample: usize,
    stage_floats: usize,
) -> (HeadSplat, Vec<HostTensor>) {
    let n = 20;
    let f = random_tensor(&[c, dims[0], dims[1], dims[2]], 12);
    let r = random_values(k * 11, 13);
    let mut g = Vec::new();
    for i in 0..k {
        let q = &r[i * 11 + 6..i * 11 + 10];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        g.extend((0..3).map(|j| centre[j] + spread[j] * r[i * 11 + j]));
        g.extend((3..6).map(|j| 0.6 + 0.4 * r[i * 11 + j]));
        g.extend(q.iter().map(|v| v / norm));
        g.push(0.5 + 0.4 * r[i * 11 + 10]);
    }
    let gauss = HostTensor::f32(&[k, 11], g);
    let f_exp = random_tensor(&[k, n * 4], 14);
    let head = HeadSplat {
        upsample,
        sh_degree: 1,
        classes: n,
        norm_weight: random_values(c, 15),
        norm_bias: random_values(c, 16),
        eps: 1e-5,
        linear_weight: Arc::new(random_values(n * c, 17)),
        linear_bias: random_values(n, 18),
        with_gaussians: true,
        keep_logits: true,
        stage_floats,
    };
    (head, vec![f, gauss, f_exp])
}

/// The self-check graph and its inputs: an image path (conv2d 7x7/2, maxpool, 1x1)
/// and a volume path (conv3d s1/s2 with residual, plane pools, upsampling, softmax,
/// layernorm, linear, gather, argmax).
pub fn graph() -> Result<(Graph, Vec<(ValueId, HostTensor)>), GraphError> {
    let mut g = Graph::new();
    let image = g.input("image", &[3, 37, 53], DType::F32);
    let volume = g.input("volume", &[8, 9, 10, 7], DType::F32);
    let indices = g.input("indices", &[5], DType::U32);

    let stem = Conv::new(
        random_tensor(&[6, 3, 7, 7], 1),
        Some(random_values(6, 2)),
        2,
        3,
    )
    .relu(true);
    let x = g.add("stem", stem, &[image])?;
    let x = g.add(
        "pool",
        MaxPool2d {
            kernel: 3,
            stride: 2,
            padding: 1,
        },
        &[x],
    )?;
    let x = g.add(
        "proj",
        Conv::new(
            random_tensor(&[5, 6, 1, 1], 3),
            Some(random_values(5, 4)),
            1,
            0,
        ),
        &[x],
    )?;
    let x = g.add("sig", UnaryOp::Sigmoid, &[x])?;
    g.output(x);

    let c1 = Conv::new(
        random_tensor(&[8, 8, 3, 3, 3], 5),
        Some(random_values(8, 6)),
        1,
        1,
    )
    .relu(true);
    let v = g.add("conv3d", c1, &[volume])?;
    let c2 = Conv::new(random_tensor(&[8, 8, 3, 3, 3], 7), None, 1, 1)
        .relu(true)
        .with_residual(true);
    let v = g.add("residual", c2, &[v, volume])?;
    let bn = ChannelAffine {
        scale: random_values(8, 8),
        shift: random_values(8, 9),
        relu: false,
    };
    let v = g.add("bn", bn, &[v])?;
    let d = g.add(
        "down",
        Conv::new(random_tensor(&[4, 8, 3, 3, 3], 10), None, 2, 1),
        &[v],
    )?;
    let up = g.add("up", Upsample3d::new(2), &[d])?;
    let t = g.add("tanh", UnaryOp::Tanh, &[up])?;
    let e = g.add("exp", UnaryOp::Exp, &[t])?;
    let m = g.add("mul", BinaryOp::Mul, &[e, up])?;
    let s = g.add("softmax", Softmax, &[m])?;
    let s = g.add("add", BinaryOp::Add, &[s, m])?;
    let ln = LayerNorm {
        weight: random_values(4, 11),
        bias: random_values(4, 12),
        eps: 1e-5,
    };
    let n = g.add("layernorm", ln, &[s])?;
    let plane = g.add("pool_xy", MaxAxis { axis: 3 }, &[v])?;
    g.output(plane);
    let a = g.add("relu", UnaryOp::Relu, &[n])?;
    let labels = g.add("argmax", Argmax, &[a])?;
    g.output(labels);
    let anchors = g.add("gather", GatherColumns, &[v, indices])?;
    let lin = Linear {
        weight: Arc::new(random_tensor(&[11, 8], 13)),
        bias: Some(random_values(11, 14)),
        relu: false,
    };
    let props = g.add("linear", lin, &[anchors])?;
    g.output(props);

    let inputs = vec![
        (image, random_tensor(&[3, 37, 53], 100)),
        (volume, random_tensor(&[8, 9, 10, 7], 101)),
        (indices, HostTensor::u32(&[5], vec![0, 629, 17, 3, 400])),
    ];
    Ok((g, inputs))
}
