//! Shared helpers of the GPU integration tests: one device per test binary, and a
//! parity check of a one-node graph against the CPU reference.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use sphere::graph::cpu::CpuExecutor;
use sphere::graph::gpu::GpuExecutor;
use sphere::ops::Op;
use sphere::{GpuContext, GpuOptions, Graph, HostTensor};

/// Poison written into every activation buffer before a run (-12345.0).
pub const POISON: u32 = 0xC640_E400;

pub fn ctx() -> &'static Arc<GpuContext> {
    static CTX: OnceLock<Arc<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| {
        if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
            // SAFETY: set once before any other thread reads the environment.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
        }
        Arc::new(GpuContext::new(&GpuOptions::default()).expect(
            "no GPU adapter: install mesa-vulkan-drivers for the software adapter llvmpipe",
        ))
    })
}

/// A device whose largest storage binding is `bytes`, to exercise split tensors.
pub fn small_binding_ctx(bytes: u64) -> Arc<GpuContext> {
    ctx();
    Arc::new(
        GpuContext::new(&GpuOptions {
            max_storage_binding: Some(bytes),
            ..Default::default()
        })
        .expect("device with a lowered binding limit"),
    )
}

/// A graph of the single node `op` on inputs shaped like `inputs`.
fn one_node_graph(op: Op, inputs: &[HostTensor]) -> (Graph, Vec<sphere::ValueId>) {
    let mut g = Graph::new();
    let ids: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, t)| g.input(&format!("in{i}"), &t.shape, t.dtype()))
        .collect();
    let y = g.add("op", op, &ids).expect("valid op");
    g.output(y);
    (g, ids)
}

/// Runs `op` on `inputs` on the GPU (poisoned outputs) and the CPU; returns
/// (gpu, cpu) outputs.
pub fn run_both_on(
    ctx: &Arc<GpuContext>,
    op: Op,
    inputs: &[HostTensor],
) -> (HostTensor, HostTensor) {
    let (g, ids) = one_node_graph(op, inputs);
    let refs: Vec<_> = ids.iter().copied().zip(inputs.iter()).collect();
    let mut gpu = GpuExecutor::new(ctx, g.clone()).expect("gpu executor");
    gpu.set_poison(Some(POISON));
    let got = gpu.run(&refs).expect("gpu run").remove(0);
    let want = CpuExecutor::new(g).unwrap().run(&refs).unwrap().remove(0);
    (got, want)
}

/// Asserts GPU ~= CPU within `atol + rtol * max|ref|` and prints the error.
pub fn assert_close(label: &str, got: &HostTensor, want: &HostTensor, atol: f32, rtol: f32) -> f32 {
    assert_eq!(got.shape, want.shape, "{label}: shapes differ");
    let err = got.max_abs_diff(want);
    let tol = atol + rtol * want.max_abs();
    println!(
        "{label}: shape {:?} max abs error {err:.3e} (tolerance {tol:.3e})",
        want.shape
    );
    assert!(err <= tol, "{label}: max abs error {err} > {tol}");
    err
}

/// Parity of `op` on the shared device with the default tolerance (SPEC §9 scale).
pub fn check(label: &str, op: Op, inputs: &[HostTensor]) -> f32 {
    let (got, want) = run_both_on(ctx(), op, inputs);
    assert_close(label, &got, &want, 1e-5, 1e-5)
}

/// Dispatches one run of a one-node graph of `op` records on `ctx`.
pub fn dispatches(ctx: &Arc<GpuContext>, op: Op, inputs: &[HostTensor]) -> usize {
    let (g, _) = one_node_graph(op, inputs);
    GpuExecutor::new(ctx, g)
        .expect("gpu executor")
        .dispatch_count()
}

/// Runs the `sphere` binary with `args` (XDG_RUNTIME_DIR set, no backtraces); returns
/// whether it succeeded and its stdout + stderr, which it also prints.
pub fn sphere_cmd(args: &[&str]) -> (bool, String) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_sphere"));
    cmd.args(args).env("RUST_BACKTRACE", "0");
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    let out = cmd.output().expect("run sphere");
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    println!("{text}");
    (out.status.success(), text)
}
