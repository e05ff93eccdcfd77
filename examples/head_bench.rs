//! Times the fused voxel head (SPEC §4.5) on the GPU: `cargo run --release --example
//! head_bench -- C X Y Z U K [RUNS]` (F_fused `[C, X, Y, Z]` upsampled by U, K
//! Gaussians spread over the grid, 20 classes, SH degree 1). `small` is
//! `32 64 64 8 4 256`, `full` `128 128 128 16 2 1024`. Prints the fastest of RUNS
//! node times (default 5) and the labels' checksum; `NOG=1`: V_voxel alone.
use std::sync::Arc;

use sphere::graph::gpu::GpuExecutor;
use sphere::ops::head::{HeadSplat, STAGE_FLOATS};
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, GpuContext, GpuOptions, Graph, HostTensor};

fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("a number"))
        .collect();
    let (c, x, y, z, u, k) = (a[0], a[1], a[2], a[3], a[4], a[5]);
    let runs = a.get(6).copied().unwrap_or(5);
    let n = 20;
    let ctx = Arc::new(GpuContext::new(&GpuOptions::default()).expect("adapter"));
    let f = random_tensor(&[c, x, y, z], 12);
    let r = random_values(k * 11, 13);
    let mut g = Vec::new();
    for i in 0..k {
        let q = &r[i * 11 + 6..i * 11 + 10];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        // Means over the whole grid (random_values lie in -1..1), scales 0.2..1.
        let dims = [x, y, z];
        g.extend((0..3).map(|j| dims[j] as f32 * (0.5 + 0.5 * r[i * 11 + j])));
        g.extend((3..6).map(|j| 0.6 + 0.4 * r[i * 11 + j]));
        g.extend(q.iter().map(|v| v / norm));
        g.push(0.5 + 0.4 * r[i * 11 + 10]);
    }
    let gauss = HostTensor::f32(&[k, 11], g);
    let f_exp = random_tensor(&[k, n * 4], 14);
    let head = HeadSplat {
        upsample: u,
        sh_degree: 1,
        classes: n,
        norm_weight: random_values(c, 15),
        norm_bias: random_values(c, 16),
        eps: 1e-5,
        linear_weight: Arc::new(random_values(n * c, 17)),
        linear_bias: random_values(n, 18),
        with_gaussians: std::env::var_os("NOG").is_none(),
        keep_logits: false,
        stage_floats: STAGE_FLOATS,
    };
    let mut graph = Graph::new();
    let ins = [(&f, "f"), (&gauss, "gaussians"), (&f_exp, "f_exp")]
        .map(|(t, name)| graph.input(name, &t.shape, DType::F32));
    let outs = graph.node("head", Op::new(head), &ins).expect("a head");
    graph.output(outs[0]);
    let mut ex = GpuExecutor::new(&ctx, graph).expect("executor");
    let feed = [(ins[0], &f), (ins[1], &gauss), (ins[2], &f_exp)];
    let labels = ex.run(&feed).expect("a run");
    let mut best = f64::INFINITY;
    for _ in 0..runs {
        ex.run(&feed).expect("a run");
        best = best.min(ex.profile().map_or(f64::NAN, |p| p.total_seconds() * 1e3));
    }
    let sum: u64 = labels[0]
        .as_u32()
        .iter()
        .enumerate()
        .map(|(i, &l)| (i as u64 % 9973 + 1) * l as u64)
        .sum();
    println!("head {c} x {x} x {y} x {z}, u {u}, K {k}: {best:.1} ms (fastest of {runs}), labels checksum {sum}");
}
