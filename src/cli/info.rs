//! `sphere info`: the adapter, its features and limits, and a self-check of every
//! operator family against the CPU references.
use clap::Args;
use sphere::backend::Backend;
use sphere::gpu::context::list_adapters;
use sphere::graph::cpu::CpuExecutor;
use sphere::tensor::TensorData;
use sphere::{selfcheck, HostTensor};

use super::common::BackendArgs;

#[derive(Args, Debug)]
pub struct InfoArgs {
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Largest difference of two outputs (label outputs count mismatches).
fn difference(a: &HostTensor, b: &HostTensor) -> f64 {
    match (&a.data, &b.data) {
        (TensorData::U32(x), TensorData::U32(y)) => {
            x.iter().zip(y).filter(|(p, q)| p != q).count() as f64
        }
        _ => a.max_abs_diff(b) as f64,
    }
}

pub fn run(args: &InfoArgs) -> anyhow::Result<()> {
    let adapters = list_adapters();
    println!("adapters found: {}", adapters.len());
    for a in &adapters {
        println!("  {} ({:?}, {:?})", a.name, a.backend, a.device_type);
    }
    let backend = args.backend.open()?;
    println!("using: {}", backend.name());
    if let Backend::Gpu(ctx) = &backend {
        print!("{}", ctx.report());
    }

    let (graph, inputs) = selfcheck::graph()?;
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let mut exec = backend.executor(graph.clone())?;
    let got = exec.run(&refs)?;
    let want = CpuExecutor::new(graph.clone())?.run(&refs)?;
    println!(
        "self-check ({} nodes, every operator family):",
        graph.nodes.len()
    );
    let mut ok = true;
    for ((v, g), w) in graph.outputs.iter().zip(&got).zip(&want) {
        let d = difference(g, w);
        let tol = if g.dtype() == sphere::DType::U32 {
            0.0
        } else {
            1e-4 + 1e-3 * w.max_abs() as f64
        };
        ok &= d <= tol;
        println!(
            "  {:<12} {:?}: max difference to cpu reference {d:.3e} (tolerance {tol:.1e})",
            graph.value(*v).name,
            g.shape
        );
    }
    anyhow::ensure!(
        ok,
        "self-check failed: the backend disagrees with the CPU references"
    );
    println!("self-check passed");
    Ok(())
}
