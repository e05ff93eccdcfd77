//! `sphere bench kernels`: GFLOP/s of the heavy kernels on the chosen backend next
//! to the plain CPU references, in the same process.
use std::time::Instant;

use clap::{Args, Subcommand};
use sphere::graph::cpu::CpuExecutor;
use sphere::ops::conv::Conv;
use sphere::ops::Op;
use sphere::selfcheck::random_tensor;
use sphere::{DType, Graph, HostTensor};

use super::common::BackendArgs;

#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand, Debug)]
pub enum BenchWhat {
    /// Micro-benchmarks of conv3d 3x3x3 (C=32, C=128) and matmul 1024^3.
    Kernels {
        #[command(flatten)]
        backend: BackendArgs,
        /// Timed runs per kernel (the median is reported).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Skip the CPU reference (it is slow).
        #[arg(long)]
        no_cpu: bool,
    },
}

struct Case {
    name: String,
    graph: Graph,
    inputs: Vec<(sphere::ValueId, HostTensor)>,
    flops: f64,
}

fn conv3d_case(c: usize, dims: [usize; 3]) -> anyhow::Result<Case> {
    let mut g = Graph::new();
    let x = g.input("x", &[c, dims[0], dims[1], dims[2]], DType::F32);
    let conv = Conv::new(random_tensor(&[c, c, 3, 3, 3], 1), Some(vec![0.1; c]), 1, 1).relu(true);
    let y = g.add("conv3d", Op::Conv(conv), &[x])?;
    g.output(y);
    let voxels: usize = dims.iter().product();
    Ok(Case {
        name: format!("conv3d 3x3x3 C={c} {}x{}x{}", dims[0], dims[1], dims[2]),
        graph: g,
        inputs: vec![(x, random_tensor(&[c, dims[0], dims[1], dims[2]], 2))],
        flops: 2.0 * (voxels * c * c * 27) as f64,
    })
}

fn matmul_case(n: usize) -> anyhow::Result<Case> {
    let mut g = Graph::new();
    let a = g.input("a", &[n, n], DType::F32);
    let b = g.input("b", &[n, n], DType::F32);
    let y = g.add("matmul", Op::MatMul, &[a, b])?;
    g.output(y);
    Ok(Case {
        name: format!("matmul {n}x{n}x{n}"),
        graph: g,
        inputs: vec![
            (a, random_tensor(&[n, n], 3)),
            (b, random_tensor(&[n, n], 4)),
        ],
        flops: 2.0 * (n * n * n) as f64,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let BenchWhat::Kernels {
        backend,
        runs,
        no_cpu,
    } = &args.what;
    let backend = backend.open()?;
    println!("backend: {}", backend.name());
    let cases = [
        conv3d_case(32, [32, 32, 16])?,
        conv3d_case(128, [16, 16, 16])?,
        matmul_case(1024)?,
    ];
    println!(
        "{:<34} {:>10} {:>9} {:>10} {:>9} {:>8} {:>10}",
        "kernel", "ms", "GFLOP/s", "cpu ms", "GFLOP/s", "speedup", "max diff"
    );
    for case in cases {
        let refs: Vec<_> = case.inputs.iter().map(|(id, t)| (*id, t)).collect();
        let mut exec = backend.executor(case.graph.clone())?;
        let out = exec.run(&refs)?; // warm-up: pipelines, first-touch
        let mut times = Vec::new();
        for _ in 0..(*runs).max(1) {
            let t0 = Instant::now();
            exec.run(&refs)?;
            let wall = t0.elapsed().as_secs_f64();
            // Prefer the device's own clock for the kernel; fall back to wall time.
            times.push(
                exec.profile()
                    .map(|p| p.total_seconds())
                    .filter(|s| *s > 0.0)
                    .unwrap_or(wall),
            );
        }
        let t = median(times);
        let (cpu_ms, cpu_gflops, diff) = if *no_cpu {
            ("-".to_string(), "-".to_string(), "-".to_string())
        } else {
            let t0 = Instant::now();
            let want = CpuExecutor::new(case.graph.clone())?.run(&refs)?;
            let tc = t0.elapsed().as_secs_f64();
            (
                format!("{:.1}", tc * 1e3),
                format!("{:.2}", case.flops / tc / 1e9),
                format!("{:.2e}", out[0].max_abs_diff(&want[0])),
            )
        };
        let speedup = cpu_ms
            .parse::<f64>()
            .map(|c| format!("{:.1}x", c / (t * 1e3)))
            .unwrap_or_else(|_| "-".into());
        println!(
            "{:<34} {:>10.1} {:>9.2} {:>10} {:>9} {:>8} {:>10}",
            case.name,
            t * 1e3,
            case.flops / t / 1e9,
            cpu_ms,
            cpu_gflops,
            speedup,
            diff
        );
    }
    Ok(())
}
