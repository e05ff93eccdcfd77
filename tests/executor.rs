//! The graph executor: determinism, GPU vs cpu backend, memory planning, profiling,
//! tensors larger than one storage binding, and errors that name the culprit.

mod common;

use std::sync::Arc;

use common::{assert_close, ctx, run_both_on, small_binding_ctx};
use sphere::graph::cpu::CpuExecutor;
use sphere::graph::gpu::GpuExecutor;
use sphere::graph::GraphError;
use sphere::ops::conv::Conv;
use sphere::ops::elementwise::{BinaryOp, ChannelAffine, UnaryOp};
use sphere::ops::launch::{DeviceCaps, Launch, TensorDesc};
use sphere::ops::matmul::{Linear, MatMul};
use sphere::ops::reduce::Softmax;
use sphere::ops::{InputMeta, Launches, Op, OpError, OpKernel, OutputMeta};
use sphere::selfcheck::{self, random_tensor, random_values};
use sphere::tensor::TensorData;
use sphere::{DType, Graph, HostTensor};

fn outputs_bytes(out: &[HostTensor]) -> Vec<Vec<u8>> {
    out.iter().map(|t| t.to_bytes()).collect()
}

#[test]
fn same_graph_twice_gives_identical_bytes() {
    let (graph, inputs) = selfcheck::graph().unwrap();
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let mut a = GpuExecutor::new(ctx(), graph.clone()).unwrap();
    let first = outputs_bytes(&a.run(&refs).unwrap());
    let second = outputs_bytes(&a.run(&refs).unwrap());
    let mut b = GpuExecutor::new(ctx(), graph).unwrap();
    let third = outputs_bytes(&b.run(&refs).unwrap());
    assert_eq!(first, second, "two runs of one executor differ");
    assert_eq!(first, third, "two executors differ");
}

#[test]
fn cpu_backend_matches_gpu_on_the_selfcheck_graph() {
    let (graph, inputs) = selfcheck::graph().unwrap();
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let gpu = GpuExecutor::new(ctx(), graph.clone())
        .unwrap()
        .run(&refs)
        .unwrap();
    let cpu = CpuExecutor::new(graph.clone()).unwrap().run(&refs).unwrap();
    for ((v, g), c) in graph.outputs.iter().zip(&gpu).zip(&cpu) {
        let name = &graph.value(*v).name;
        match (&g.data, &c.data) {
            (TensorData::U32(a), TensorData::U32(b)) => {
                assert_eq!(a, b, "{name}");
                println!("{name}: labels equal");
            }
            _ => {
                assert_close(name, g, c, 1e-4, 1e-3);
            }
        }
    }
}

/// Two graphs run one after another in shared activation buffers (what the engine
/// does with its image encoder and scene graph) give the bytes of separate executors,
/// in any order of runs, and hold fewer buffer bytes than both plans.
#[test]
fn executors_sharing_buffers_give_the_bytes_of_separate_ones() {
    let (first, first_inputs) = selfcheck::graph().unwrap();
    // A second graph of other shapes: a 3x3 conv, then a softmax over its channels.
    let mut second = Graph::new();
    let x = second.input("x", &[5, 13, 11], DType::F32);
    let conv = Conv::new(
        random_tensor(&[6, 5, 3, 3], 81),
        Some(random_values(6, 82)),
        1,
        1,
    );
    let y = second.add("conv", Op::new(conv), &[x]).unwrap();
    let z = second.add("softmax", Op::new(Softmax), &[y]).unwrap();
    second.output(z);
    let x_value = random_tensor(&[5, 13, 11], 83);
    let refs_a: Vec<_> = first_inputs.iter().map(|(id, t)| (*id, t)).collect();
    let refs_b = [(x, &x_value)];

    let mut alone_a = GpuExecutor::new(ctx(), first.clone()).unwrap();
    let mut alone_b = GpuExecutor::new(ctx(), second.clone()).unwrap();
    let want_a = outputs_bytes(&alone_a.run(&refs_a).unwrap());
    let want_b = outputs_bytes(&alone_b.run(&refs_b).unwrap());

    let mut pair = GpuExecutor::new_sharing(ctx(), vec![first, second]).unwrap();
    let mut b = pair.pop().unwrap();
    let mut a = pair.pop().unwrap();
    assert!(a.shares_buffers_with(&b) && !a.shares_buffers_with(&alone_a));
    for e in [&mut a, &mut b] {
        // Garbage left by the other graph must not matter: poison before each run.
        e.set_poison(Some(0x7fc0_0001));
    }
    for _ in 0..2 {
        assert_eq!(outputs_bytes(&b.run(&refs_b).unwrap()), want_b);
        assert_eq!(outputs_bytes(&a.run(&refs_a).unwrap()), want_a);
    }
    let (pa, pb) = (
        a.memory_plan().planned_bytes(),
        b.memory_plan().planned_bytes(),
    );
    // The arena's buffers, less the scratch textures both graphs' convs share (each
    // as large as the larger graph's: here one graph needs the larger of both).
    let buffers = |e: &GpuExecutor| e.arena_bytes() - e.scratch_bytes();
    println!(
        "shared {} bytes (and {} bytes of scratch textures) against {pa} + {pb}",
        buffers(&a),
        a.scratch_bytes()
    );
    assert_eq!(a.arena_bytes(), b.arena_bytes());
    assert_eq!(
        a.scratch_bytes(),
        alone_a.scratch_bytes().max(alone_b.scratch_bytes())
    );
    assert!(buffers(&a) >= pa.max(pb));
    assert!(buffers(&a) < pa + pb);
    assert_eq!(buffers(&alone_a), pa);
}

#[test]
fn planner_reuses_buffers_without_overlap() {
    let (graph, _) = selfcheck::graph().unwrap();
    let exec = GpuExecutor::new(ctx(), graph.clone()).unwrap();
    let plan = exec.memory_plan();
    println!(
        "planned {} bytes in {} slots vs naive {} bytes; constants {} bytes",
        plan.planned_bytes(),
        plan.slot_bytes.len(),
        plan.naive_bytes(),
        exec.const_bytes()
    );
    assert!(plan.planned_bytes() < plan.naive_bytes());
    assert!(plan.slot_bytes.len() < plan.requests.len());
    for (i, a) in plan.requests.iter().enumerate() {
        assert!(plan.slot_bytes[plan.slot_of[i]] >= a.bytes);
        for (j, b) in plan.requests.iter().enumerate().skip(i + 1) {
            if plan.slot_of[i] == plan.slot_of[j] {
                let disjoint = a.last < b.first || b.last < a.first;
                assert!(disjoint, "{:?} and {:?} share a slot while both live", a, b);
            }
        }
    }
}

#[test]
fn topological_order_respects_dependencies() {
    let (graph, _) = selfcheck::graph().unwrap();
    let order = graph.topo_order().unwrap();
    assert_eq!(order.len(), graph.nodes.len());
    let pos: Vec<usize> = (0..order.len())
        .map(|n| order.iter().position(|&o| o == n).unwrap())
        .collect();
    for (n, node) in graph.nodes.iter().enumerate() {
        for v in &node.inputs {
            if let sphere::graph::ValueKind::Computed { node: p } = graph.value(*v).kind {
                assert!(
                    pos[p] < pos[n],
                    "{} runs before its input {}",
                    node.name,
                    graph.nodes[p].name
                );
            }
        }
    }
}

#[test]
fn per_node_gpu_times_when_supported() {
    let (graph, inputs) = selfcheck::graph().unwrap();
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let mut exec = GpuExecutor::new(ctx(), graph.clone()).unwrap();
    exec.run(&refs).unwrap();
    match exec.profile() {
        Some(p) => {
            print!("{}", p.table());
            assert_eq!(p.nodes.len(), graph.nodes.len());
            assert!(p.total_seconds() > 0.0);
            assert!(p.nodes.iter().any(|n| n.kind == "conv3d" && n.flops > 0));
        }
        None => assert!(
            !ctx().has_timestamps(),
            "timestamps supported but no profile"
        ),
    }
    // Profiling off gives the same bytes.
    let with = outputs_bytes(&exec.run(&refs).unwrap());
    exec.set_profiling(false);
    assert_eq!(with, outputs_bytes(&exec.run(&refs).unwrap()));
}

/// With launch timing every dispatch is timed alone: the kernels' launch counts add
/// up to the executor's dispatches, a node's time is the sum of its launches', and
/// the outputs are the bytes of an untimed run.
#[test]
fn launch_times_cover_every_dispatch() {
    let (graph, inputs) = selfcheck::graph().unwrap();
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let mut exec = GpuExecutor::new(ctx(), graph.clone()).unwrap();
    let plain = outputs_bytes(&exec.run(&refs).unwrap());
    exec.set_launch_timing(true);
    let timed = outputs_bytes(&exec.run(&refs).unwrap());
    assert_eq!(plain, timed, "launch timing changed the outputs");
    let Some(p) = exec.profile() else {
        assert!(
            !ctx().has_timestamps(),
            "timestamps supported but no profile"
        );
        return;
    };
    assert_eq!(p.source, "host clock a launch");
    assert_eq!(p.nodes.len(), graph.nodes.len());
    for n in &p.nodes {
        let sum: f64 = n.launches.iter().map(|l| l.seconds).sum();
        assert_eq!(n.seconds, sum, "node {}", n.name);
        for l in &n.launches {
            let (shader, entry) = l.kernel.split_once(':').expect("shader:entry");
            assert!(
                shader.ends_with(".wgsl") && !entry.is_empty(),
                "{}",
                l.kernel
            );
        }
    }
    let kernels = p.kernels();
    let launches: usize = kernels.iter().map(|k| k.count).sum();
    assert_eq!(launches, exec.dispatch_count());
    assert!(kernels.windows(2).all(|w| w[0].seconds >= w[1].seconds));
    assert!(
        kernels.iter().any(|k| k.kernel.contains("conv")),
        "{kernels:?}"
    );
    // Off again: one submission a node, no launches listed.
    exec.set_launch_timing(false);
    assert_eq!(plain, outputs_bytes(&exec.run(&refs).unwrap()));
    let p = exec.profile().expect("a profile");
    assert!(p.nodes.iter().all(|n| n.launches.is_empty()));
}

#[test]
fn tensor_over_the_real_binding_limit() {
    // 34 x 1024 x 1024 f32 = 136 MiB, over llvmpipe's 128 MiB binding limit.
    let limit = ctx().max_binding();
    let rows = (limit / (1024 * 1024 * 4)) as usize + 2;
    let shape = [rows, 1024, 1024];
    let mut g = Graph::new();
    let a = g.input("a", &shape, DType::F32);
    let b = g.input("b", &shape, DType::F32);
    let s = g.add("add", Op::new(BinaryOp::Add), &[a, b]).unwrap();
    let affine = ChannelAffine {
        scale: random_values(rows, 1),
        shift: random_values(rows, 2),
        relu: false,
    };
    let s = g.add("affine", Op::new(affine), &[s]).unwrap();
    let y = g.add("relu", Op::new(UnaryOp::Relu), &[s]).unwrap();
    g.output(y);
    let ta = random_tensor(&shape, 3);
    let tb = random_tensor(&shape, 4);
    let refs = [(a, &ta), (b, &tb)];
    let mut exec = GpuExecutor::new(ctx(), g.clone()).unwrap();
    println!(
        "{} bytes per tensor, limit {limit}, {} dispatches",
        4 * rows * 1024 * 1024,
        exec.dispatch_count()
    );
    assert!(
        exec.dispatch_count() >= 6,
        "each op should run in at least two parts"
    );
    let got = exec.run(&refs).unwrap().remove(0);
    let want = CpuExecutor::new(g).unwrap().run(&refs).unwrap().remove(0);
    assert_close("136 MiB add+affine+relu", &got, &want, 1e-6, 1e-6);
}

#[test]
fn split_conv_matmul_linear_under_a_lowered_binding_limit() {
    let small = small_binding_ctx(16 * 1024);
    // conv3d: 12 input channels x 504 voxels (24 KiB) -> 2 input parts; 10 output channels.
    let conv = Conv::new(
        random_tensor(&[10, 12, 3, 3, 3], 5),
        Some(random_values(10, 6)),
        1,
        1,
    )
    .relu(true)
    .with_residual(true)
    // The direct kernels' parts (the Winograd path's: tests/winograd_gpu.rs).
    .winograd(false);
    let conv_inputs = [
        random_tensor(&[12, 9, 8, 7], 7),
        random_tensor(&[10, 9, 8, 7], 8),
    ];
    // 2 input parts x 2 output parts (10 channels x 2 KiB = 20 KiB), each input part
    // staged in the scratch texture before its products.
    assert_eq!(
        common::dispatches(&small, Op::new(conv.clone()), &conv_inputs),
        8
    );
    let (got, want) = run_both_on(&small, Op::new(conv.clone()), &conv_inputs);
    assert_close("split conv3d + residual", &got, &want, 1e-5, 1e-5);
    // The same split on the portable kernel (conv.wgsl).
    let plain = common::small_binding_ctx_with(16 * 1024, true);
    assert_eq!(
        common::dispatches(&plain, Op::new(conv.clone()), &conv_inputs),
        4
    );
    let (got, want) = run_both_on(&plain, Op::new(conv), &conv_inputs);
    assert_close(
        "split conv3d + residual (portable)",
        &got,
        &want,
        1e-5,
        1e-5,
    );
    let conv = Conv::new(random_tensor(&[9, 13, 3, 3], 9), None, 2, 1);
    let (got, want) = run_both_on(&small, Op::new(conv), &[random_tensor(&[13, 31, 29], 10)]);
    assert_close("split conv2d stride 2", &got, &want, 1e-5, 1e-5);
    let mm = [random_tensor(&[300, 20], 11), random_tensor(&[20, 36], 12)];
    assert!(common::dispatches(&small, Op::new(MatMul), &mm) >= 3);
    let (got, want) = run_both_on(&small, Op::new(MatMul), &mm);
    assert_close("split matmul", &got, &want, 1e-5, 1e-5);
    let lin = Linear {
        weight: Arc::new(random_tensor(&[17, 13], 13)),
        bias: Some(random_values(17, 14)),
        relu: true,
    };
    let (got, want) = run_both_on(&small, Op::new(lin), &[random_tensor(&[401, 13], 15)]);
    assert_close("split linear", &got, &want, 1e-5, 1e-5);
    // An op that cannot split says so and names the node.
    let mut g = Graph::new();
    let x = g.input("x", &[3, 40, 40], DType::F32);
    let y = g.add("big_softmax", Op::new(Softmax), &[x]).unwrap();
    g.output(y);
    let err = GpuExecutor::new(&small, g)
        .err()
        .expect("softmax over 16 KiB must fail")
        .to_string();
    assert!(
        err.contains("big_softmax") && err.contains("largest storage binding"),
        "{err}"
    );
}

#[test]
fn errors_name_the_node_or_input() {
    let mut g = Graph::new();
    let x = g.input("image", &[3, 8, 8], DType::F32);
    let conv = Conv::new(random_tensor(&[4, 5, 3, 3], 1), None, 1, 1);
    let err = g
        .add("image.stem.conv", Op::new(conv), &[x])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("image.stem.conv") && err.contains("[3, 8, 8]"),
        "{err}"
    );

    let y = g.add("relu", Op::new(UnaryOp::Relu), &[x]).unwrap();
    g.output(y);
    let mut exec = CpuExecutor::new(g.clone()).unwrap();
    let wrong = HostTensor::zeros(&[3, 8, 9], DType::F32);
    let err = exec.run(&[(x, &wrong)]).unwrap_err();
    assert!(matches!(err, GraphError::InputMismatch { .. }));
    assert!(err.to_string().contains("image"), "{err}");
    let err = exec.run(&[]).unwrap_err().to_string();
    assert!(err.contains("\"image\" was not supplied"), "{err}");
}

#[test]
fn a_graph_larger_than_the_device_is_refused_before_allocating() {
    // 2 x 40000 x 40000 f32 = 12.8 GB: more than llvmpipe's max_buffer_size per part.
    let mut g = Graph::new();
    let x = g.input("x", &[2, 40_000, 40_000], DType::F32);
    let y = g.add("relu", Op::new(UnaryOp::Relu), &[x]).unwrap();
    g.output(y);
    let err = GpuExecutor::new(ctx(), g)
        .err()
        .expect("must be refused")
        .to_string();
    println!("{err}");
    assert!(err.contains("largest storage binding"), "{err}");
    // A memory budget: the self-check graph needs ~100 kB of activations.
    let capped = std::sync::Arc::new(
        sphere::GpuContext::new(&sphere::GpuOptions {
            memory_budget: Some(10_000),
            ..Default::default()
        })
        .unwrap(),
    );
    let (graph, _) = selfcheck::graph().unwrap();
    let err = GpuExecutor::new(&capped, graph)
        .err()
        .expect("over budget")
        .to_string();
    println!("{err}");
    assert!(
        err.contains("bytes of activations, more than the 10000 bytes"),
        "{err}"
    );
}

#[test]
fn a_lost_device_is_an_error_not_a_panic() {
    ctx(); // sets XDG_RUNTIME_DIR when missing
    let own = std::sync::Arc::new(sphere::GpuContext::new(&Default::default()).unwrap());
    let (graph, inputs) = selfcheck::graph().unwrap();
    let refs: Vec<_> = inputs.iter().map(|(id, t)| (*id, t)).collect();
    let mut exec = GpuExecutor::new(&own, graph.clone()).unwrap();
    exec.run(&refs).unwrap();
    own.device.destroy();
    let _ = own.device.poll(wgpu::PollType::wait_indefinitely());
    let err = exec
        .run(&refs)
        .expect_err("a run on a destroyed device must fail")
        .to_string();
    println!("{err}");
    assert!(
        err.contains("lost") || err.contains("GPU error") || err.contains("readback"),
        "{err}"
    );
    // Building on the lost device fails cleanly too.
    let err = GpuExecutor::new(&own, graph)
        .err()
        .expect("must fail")
        .to_string();
    assert!(err.contains("lost") || err.contains("GPU error"), "{err}");
}

#[test]
fn upload_and_download_every_dtype() {
    use half::f16;
    let n = 17 * 13 * 5;
    let tensors = [
        HostTensor::f32(&[17, 13, 5], random_values(n, 50)),
        HostTensor::f16(
            &[n],
            random_values(n, 51)
                .into_iter()
                .map(f16::from_f32)
                .collect(),
        ),
        HostTensor::u32(
            &[n],
            (0..n as u32)
                .map(|v| v.wrapping_mul(2_654_435_761))
                .collect(),
        ),
        HostTensor::i32(&[5, 13, 17], (0..n as i32).map(|v| v * -7919).collect()),
    ];
    for t in tensors {
        // A graph whose output is its input: written to the device and read back.
        let mut g = Graph::new();
        let x = g.input("x", &t.shape, t.dtype());
        g.output(x);
        let mut exec = GpuExecutor::new(ctx(), g).unwrap();
        let back = exec.run(&[(x, &t)]).unwrap().remove(0);
        assert_eq!(back, t, "{:?} round trip", t.dtype());
    }
}

/// An op defined outside the crate, as every op is: one type implementing `OpKernel`.
/// Its launch hands unary.wgsl two parameter words where the shader declares one.
#[derive(Debug)]
struct WrongParams;

impl OpKernel for WrongParams {
    fn name(&self) -> &'static str {
        "wrong_params"
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        Ok(vec![(ins[0].0.to_vec(), DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![ins[0].clone()]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let n = ins[0].numel() as u32;
        Ok(vec![Launch::new("unary.wgsl", "main", &[n, 0u32])
            .inputs(0..1)
            .outputs(0..1)
            .threads(n as u64)])
    }
}

#[test]
fn kernel_params_of_the_wrong_size_fail_the_build_naming_the_kernel() {
    let mut g = Graph::new();
    let x = g.input("x", &[8], DType::F32);
    let y = g.add("odd.op", WrongParams, &[x]).unwrap();
    g.output(y);
    // The cpu backend runs the reference; the GPU refuses the launch.
    assert!(CpuExecutor::new(g.clone()).is_ok());
    let err = GpuExecutor::new(ctx(), g)
        .err()
        .expect("a wrong-size params struct must be refused")
        .to_string();
    println!("{err}");
    assert!(
        err.contains("odd.op")
            && err.contains("unary.wgsl:main")
            && err.contains("8 bytes")
            && err.contains("4 bytes"),
        "{err}"
    );
}
