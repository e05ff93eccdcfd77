//! Times the fused voxel head (SPEC §4.5) on the GPU: `cargo run --release --example
//! head_bench -- C X Y Z U K [RUNS]` (F_fused `[C, X, Y, Z]` upsampled by U, K
//! Gaussians spread over the grid, 20 classes, SH degree 1: `selfcheck::random_head`). `small` is
//! `32 64 64 8 4 256`, `full` `128 128 128 16 2 1024`. Prints the fastest of RUNS
//! node times (default 5) and the labels' checksum; `NOG=1`: V_voxel alone.
use std::sync::Arc;

use sphere::graph::gpu::GpuExecutor;
use sphere::ops::head::STAGE_FLOATS;
use sphere::ops::Op;
use sphere::selfcheck::random_head;
use sphere::{DType, GpuContext, GpuOptions, Graph};

fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("a number"))
        .collect();
    let (c, x, y, z, u, k) = (a[0], a[1], a[2], a[3], a[4], a[5]);
    let runs = a.get(6).copied().unwrap_or(5);
    let ctx = Arc::new(GpuContext::new(&GpuOptions::default()).expect("adapter"));
    // Gaussian means over the whole grid.
    let half = [x, y, z].map(|d| d as f32 / 2.0);
    let (mut head, ins) = random_head(c, [x, y, z], k, [half, half], u, STAGE_FLOATS);
    head.with_gaussians = std::env::var_os("NOG").is_none();
    head.keep_logits = false;
    let [f, gauss, f_exp] = &ins[..] else {
        unreachable!("three inputs")
    };
    let mut graph = Graph::new();
    let ids = [(f, "f"), (gauss, "gaussians"), (f_exp, "f_exp")]
        .map(|(t, name)| graph.input(name, &t.shape, DType::F32));
    let outs = graph.node("head", Op::new(head), &ids).expect("a head");
    graph.output(outs[0]);
    let mut ex = GpuExecutor::new(&ctx, graph).expect("executor");
    let feed = [(ids[0], f), (ids[1], gauss), (ids[2], f_exp)];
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
