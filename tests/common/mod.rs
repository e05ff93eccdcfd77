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

/// A device without subgroup operations: the kernels' portable variants (the default
/// context uses the subgroup ones where the adapter offers them, as llvmpipe does).
pub fn plain_ctx() -> &'static Arc<GpuContext> {
    static PLAIN: OnceLock<Arc<GpuContext>> = OnceLock::new();
    PLAIN.get_or_init(|| {
        ctx();
        Arc::new(
            GpuContext::new(&GpuOptions {
                no_subgroups: true,
                ..Default::default()
            })
            .expect("device without subgroups"),
        )
    })
}

/// [`check`] on both kernel variants: subgroups (where offered) and portable.
pub fn check_variants(label: &str, op: Op, inputs: &[HostTensor]) -> f32 {
    let (got, want) = run_both_on(plain_ctx(), op.clone(), inputs);
    assert_close(&format!("{label} (portable)"), &got, &want, 1e-5, 1e-5);
    check(label, op, inputs)
}

/// A device whose largest storage binding is `bytes`, to exercise split tensors.
pub fn small_binding_ctx(bytes: u64) -> Arc<GpuContext> {
    small_binding_ctx_with(bytes, false)
}

/// [`small_binding_ctx`], optionally without subgroups (the portable kernels).
pub fn small_binding_ctx_with(bytes: u64, no_subgroups: bool) -> Arc<GpuContext> {
    ctx();
    Arc::new(
        GpuContext::new(&GpuOptions {
            max_storage_binding: Some(bytes),
            no_subgroups,
            ..Default::default()
        })
        .expect("device with a lowered binding limit"),
    )
}

/// A graph of the single node `op` on inputs shaped like `inputs`, its first `keep`
/// outputs read back (the rest are scratch).
fn one_node_graph(op: Op, inputs: &[HostTensor], keep: usize) -> (Graph, Vec<sphere::ValueId>) {
    let mut g = Graph::new();
    let ids: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, t)| g.input(&format!("in{i}"), &t.shape, t.dtype()))
        .collect();
    let outs = g.node("op", op, &ids).expect("valid op");
    for &o in outs.iter().take(keep) {
        g.output(o);
    }
    (g, ids)
}

/// Runs `op` on `inputs` on the GPU (poisoned outputs) and the CPU; returns
/// (gpu, cpu) outputs.
pub fn run_both_on(
    ctx: &Arc<GpuContext>,
    op: Op,
    inputs: &[HostTensor],
) -> (HostTensor, HostTensor) {
    let (mut got, mut want) = run_node_outputs(ctx, op, inputs, 1);
    (got.remove(0), want.remove(0))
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

/// [`check`] for an op whose output may be f16 storage: both sides widened to f32,
/// within 1e-2 (f16 rounding) when it is f16, else the default tolerance.
pub fn check_any_dtype(label: &str, op: Op, inputs: &[HostTensor]) -> f32 {
    let (got, want) = run_both_on(ctx(), op, inputs);
    if got.dtype() == sphere::DType::F16 {
        let f32_of = |t: &HostTensor| sphere::ops::cast::cast_cpu(t, sphere::DType::F32);
        assert_close(label, &f32_of(&got), &f32_of(&want), 1e-2, 1e-2)
    } else {
        assert_close(label, &got, &want, 1e-5, 1e-5)
    }
}

/// Dispatches one run of a one-node graph of `op` records on `ctx`.
pub fn dispatches(ctx: &Arc<GpuContext>, op: Op, inputs: &[HostTensor]) -> usize {
    let (g, _) = one_node_graph(op, inputs, 1);
    GpuExecutor::new(ctx, g)
        .expect("gpu executor")
        .dispatch_count()
}

/// The adapter the GPU tests run on: the one `sphere` picks by default too.
pub fn adapter_name() -> &'static str {
    &ctx().info.name
}

/// Asserts that a `sphere` command's output says it ran on the tests' adapter ("... on
/// NAME (Backend)"), not on the cpu backend `--backend auto` falls back to.
pub fn assert_on_adapter(text: &str) {
    let want = format!(" on {} (", adapter_name());
    assert!(
        text.contains(&want),
        "expected the run on the adapter {:?}: {text}",
        adapter_name()
    );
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

/// Runs a one-node graph of `op` on the GPU (poisoned buffers) and the CPU reference,
/// reading back its first `keep` outputs (the rest are scratch); returns (gpu, cpu).
pub fn run_node_outputs(
    ctx: &Arc<GpuContext>,
    op: Op,
    inputs: &[HostTensor],
    keep: usize,
) -> (Vec<HostTensor>, Vec<HostTensor>) {
    let (g, ids) = one_node_graph(op, inputs, keep);
    let refs: Vec<_> = ids.iter().copied().zip(inputs.iter()).collect();
    let mut gpu = GpuExecutor::new(ctx, g.clone()).expect("gpu executor");
    gpu.set_poison(Some(POISON));
    let got = gpu.run(&refs).expect("gpu run");
    let want = CpuExecutor::new(g).unwrap().run(&refs).unwrap();
    (got, want)
}

/// Lifting 2 frames of `c` x 5 x 7 random features (seed `seed`) onto 9 x 7 x 4 voxels:
/// u = (8 y + 100) / (x + 0.5), v = (8 z + 20) / (x + 0.5), the second frame shifted;
/// most voxels in view, the near ones outside, some taps past the feature map's edges.
/// Returns the op and its inputs (features, projections).
pub fn lift_case(c: usize, seed: u64) -> (sphere::ops::lift::Lift, Vec<HostTensor>) {
    use sphere::ops::lift::{Lift, PROJ_STRIDE};
    let (t, hf, wf) = (2, 5, 7);
    let lift = Lift {
        grid: [9, 7, 4],
        origin: [0.0, 0.0, 0.0],
        voxel_size: 1.0,
        image: [hf * 16, wf * 16],
        stride: 16.0,
    };
    let mut proj = vec![0.0f32; t * PROJ_STRIDE];
    for (f, shift) in [(0usize, 0.0f32), (1, 9.0)] {
        let m = [
            0.0,
            8.0,
            0.0,
            100.0 + shift,
            0.0,
            0.0,
            8.0,
            20.0,
            1.0,
            0.0,
            0.0,
            0.5,
        ];
        proj[f * PROJ_STRIDE..f * PROJ_STRIDE + 12].copy_from_slice(&m);
        proj[f * PROJ_STRIDE + 12] = 1.0;
    }
    let feats = sphere::selfcheck::random_tensor(&[t, c, hf, wf], seed);
    (lift, vec![feats, HostTensor::f32(&[t, PROJ_STRIDE], proj)])
}

/// A fused head (`sh_degree` 1, 20 classes, `c` channels, x2 upsampling) on a random
/// `[c, 9, 7, 4]` feature grid with `k` random Gaussians whose means lie within
/// `spread` voxels of (4.5, 3.5, 2.0); returns the op and its inputs.
pub fn head_case(c: usize, k: usize, spread: [f32; 3]) -> (Op, Vec<HostTensor>) {
    head_case_upsampled(c, k, spread, 2)
}

/// [`head_case`] with upsampling factor `upsample`.
pub fn head_case_upsampled(
    c: usize,
    k: usize,
    spread: [f32; 3],
    upsample: usize,
) -> (Op, Vec<HostTensor>) {
    head_case_staged(c, k, spread, upsample, sphere::ops::head::STAGE_FLOATS)
}

/// [`head_case_upsampled`] staging at most `stage_floats` floats of the features at
/// once in the scratch texture (0: none, read from storage).
pub fn head_case_staged(
    c: usize,
    k: usize,
    spread: [f32; 3],
    upsample: usize,
    stage_floats: usize,
) -> (Op, Vec<HostTensor>) {
    // The features' grid is 9 x 7 x 4; the Gaussians centre on (4.5, 3.5, 2.0).
    let (head, ins) = sphere::selfcheck::random_head(
        c,
        [9, 7, 4],
        k,
        [[4.5, 3.5, 2.0], spread],
        upsample,
        stage_floats,
    );
    (Op::new(head), ins)
}
