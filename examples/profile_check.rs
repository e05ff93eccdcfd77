//! Per-node GPU times against wall clock for a chain conv1x1 -> Winograd 3x3 -> conv1x1
//! -> Winograd 3x3 -> conv1x1 (a check of the timestamps around scratch-texture nodes).
use std::sync::Arc;
use std::time::Instant;

use sphere::graph::gpu::GpuExecutor;
use sphere::ops::conv::Conv;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::{DType, GpuContext, GpuOptions, Graph};

fn main() {
    let ctx = Arc::new(GpuContext::new(&GpuOptions::default()).expect("adapter"));
    let c = 128;
    let (h, w) = (96, 304);
    let x = random_tensor(&[c, h, w], 1);
    let mut g = Graph::new();
    let xv = g.input("x", &x.shape, DType::F32);
    let mut v = xv;
    let ks: Vec<usize> = std::env::var("KS").map_or(vec![1, 3, 1, 3, 1], |s| {
        s.split(",").map(|k| k.parse().unwrap()).collect()
    });
    for (i, k) in ks.iter().enumerate() {
        let conv = Conv::new(
            random_tensor(&[c, c, *k, *k], 2 + i as u64),
            Some(random_values(c, 3)),
            1,
            k / 2,
        );
        v = g
            .add(&format!("conv{i}_k{k}"), Op::new(conv), &[v])
            .unwrap();
    }
    g.output(v);
    let mut ex = GpuExecutor::new(&ctx, g).expect("executor");
    ex.run(&[(xv, &x)]).unwrap();
    for _ in 0..2 {
        let t = Instant::now();
        ex.run(&[(xv, &x)]).unwrap();
        let wall = t.elapsed().as_secs_f64() * 1e3;
        let p = ex.profile().unwrap();
        println!("wall {wall:.1} ms, nodes {:.1} ms", p.total_seconds() * 1e3);
        for n in &p.nodes {
            println!("  {:>10}: {:.1} ms", n.name, n.seconds * 1e3);
        }
    }
}
