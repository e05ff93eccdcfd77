//! Typed kernel parameters: every launch the model (tiny and small, f32 and f16
//! storage, both kernel variants), the stereo matcher and the self-check produce passes the pipeline
//! cache's check of its `#[repr(C)]` params against the `Params` struct naga reflects
//! for its shader — without a device — and a struct of the wrong size is refused with
//! the kernel and both sizes named.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use bytemuck::{Pod, Zeroable};
use sphere::assets::DEFAULT_MODEL;
use sphere::gpu::pipelines::{
    check_kernel_params, check_params, params_layout, ParamsLayout, PipelineError,
};
use sphere::gpu::shaders;
use sphere::graph::dispatch::{self, DeviceLimits};
use sphere::graph::storage;
use sphere::model::{engine, Config, EngineOptions, Precision, Weights};
use sphere::ops::launch::{DeviceCaps, Launch};
use sphere::stereo::{sgm_graph, SgmConfig};
use sphere::{DType, Graph};

/// wgpu's default largest storage binding (128 MiB), what llvmpipe offers too.
const MAX_BINDING: u64 = 128 << 20;

/// The engine's two graphs (image encoder, scene), as `Engine::new` builds them.
fn model_graphs(cfg: &Config, w: &Weights, storage: DType, keep_stages: bool) -> [Graph; 2] {
    let options = EngineOptions {
        precision: if storage == DType::F16 {
            Precision::F16
        } else {
            Precision::F32
        },
        keep_stages,
        ..Default::default()
    };
    let graphs = engine::model_graphs(cfg, w, options).unwrap();
    [graphs.image, graphs.scene]
}

/// Checks every launch of `graph` on devices with and without subgroups; records the
/// (shader, entry) pairs it saw.
fn check_graph(
    label: &str,
    graph: &Graph,
    max_binding: u64,
    layouts: &mut HashMap<&'static str, Option<ParamsLayout>>,
    seen: &mut BTreeSet<(&'static str, &'static str)>,
) -> usize {
    let order = graph.topo_order().unwrap();
    let descs = storage::describe(graph, max_binding).unwrap();
    let mut launches = 0;
    for subgroups in [true, false] {
        let limits = DeviceLimits {
            caps: if subgroups {
                DeviceCaps::with_subgroups(8)
            } else {
                DeviceCaps::default()
            },
            max_workgroups: 65535,
            shader_f16: true,
        };
        let steps = dispatch::resolve(graph, &order, &descs, limits)
            .unwrap_or_else(|e| panic!("{label}: {e}"));
        for r in steps.iter().flat_map(|s| &s.launches) {
            let l = &r.launch;
            let layout = *layouts.entry(l.shader).or_insert_with(|| {
                params_layout(&shaders::validate(l.shader).expect("valid shader"))
            });
            if let Err(e) = check_params(l.shader, l.entry, layout, l.params.len()) {
                panic!("{label} (subgroups {subgroups}): {e}");
            }
            seen.insert((l.shader, l.entry));
            launches += 1;
        }
    }
    launches
}

#[test]
fn every_model_and_stereo_launch_matches_its_shader_params() {
    let mut layouts = HashMap::new();
    let mut seen = BTreeSet::new();
    let mut total = 0;
    let tiny = Weights::read(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny/weights.safetensors"),
    )
    .unwrap();
    let small = Weights::from_bytes(DEFAULT_MODEL.expect("embedded model"), "embedded").unwrap();
    for (name, w, keeps) in [
        ("tiny", &tiny, &[false, true][..]),
        ("small", &small, &[false]),
    ] {
        let cfg = w.config.clone().unwrap();
        for storage in [DType::F32, DType::F16] {
            for &keep in keeps {
                for (i, g) in model_graphs(&cfg, w, storage, keep).iter().enumerate() {
                    let label = format!("{name} {storage:?} keep {keep} graph {i}");
                    total += check_graph(&label, g, MAX_BINDING, &mut layouts, &mut seen);
                }
            }
        }
    }
    for (paths, median, max_binding) in [(4, true, MAX_BINDING), (8, false, 256 << 10)] {
        let cfg = SgmConfig {
            paths,
            median,
            ..SgmConfig::default()
        };
        let (g, _, _) = sgm_graph(200, 60, &cfg).unwrap();
        let label = format!("stereo {paths} paths, binding {max_binding}");
        total += check_graph(&label, &g, max_binding, &mut layouts, &mut seen);
    }
    let (g, _) = sphere::selfcheck::graph().unwrap();
    total += check_graph("selfcheck", &g, MAX_BINDING, &mut layouts, &mut seen);
    // The Winograd kernels (`full`'s 128-channel convolutions run them; tiny's and
    // small's have too few channels), 3D and 2D, f32 and f16 outputs.
    let mut g = Graph::new();
    let x3 = g.input("x3", &[8, 9, 7, 16], DType::F32);
    let x2 = g.input("x2", &[8, 13, 11], DType::F32);
    for (name, x, k, out) in [
        ("w3", x3, vec![8, 8, 3, 3, 3], DType::F32),
        ("w2", x2, vec![8, 8, 3, 3], DType::F16),
    ] {
        let conv =
            sphere::ops::conv::Conv::new(sphere::selfcheck::random_tensor(&k, 1), None, 1, 1)
                .winograd_min_channels(1)
                .storing(out);
        let y = g.add(name, sphere::ops::Op::new(conv), &[x]).unwrap();
        g.output(y);
    }
    total += check_graph("winograd convs", &g, MAX_BINDING, &mut layouts, &mut seen);
    println!("{total} launches of {} kernels checked:", seen.len());
    for (shader, entry) in &seen {
        println!("  {shader}:{entry}");
    }
    for kernel in [
        ("conv_tiled.wgsl", "main_k3s1"),
        ("conv_tiled.wgsl", "main_k3s2"),
        ("conv_tiled.wgsl", "main_k7s2"),
        ("winograd_input.wgsl", "main"),
        ("winograd_gemm.wgsl", "main"),
        ("winograd_gemm4.wgsl", "main"),
        ("winograd_output.wgsl", "main"),
        ("conv_tiled.wgsl", "main_k1"),
        ("conv.wgsl", "main"),
        ("matmul_vec4.wgsl", "main"),
        ("lift.wgsl", "main"),
        ("tpv.wgsl", "main"),
        ("topk.wgsl", "scatter"),
        ("head.wgsl", "main"),
        ("head_bin.wgsl", "bin"),
        ("stereo_aggregate.wgsl", "lines"),
        ("stereo_texture.wgsl", "main"),
    ] {
        assert!(seen.contains(&kernel), "{kernel:?} was not checked");
    }
}

/// Two words where unary.wgsl's `Params { n: u32 }` has one.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TwoWords {
    n: u32,
    extra: u32,
}

#[test]
fn a_params_struct_of_the_wrong_size_is_refused() {
    let l = Launch::new("unary.wgsl", "main", &TwoWords { n: 4, extra: 0 });
    let err = check_kernel_params(l.shader, l.entry, l.params.len()).unwrap_err();
    println!("{err}");
    assert_eq!(
        err,
        PipelineError::ParamsSize {
            shader: "unary.wgsl".into(),
            entry: "main".into(),
            rust: 8,
            wgsl: 4,
        }
    );
    let msg = err.to_string();
    assert!(
        msg.contains("unary.wgsl:main") && msg.contains("8 bytes") && msg.contains("4 bytes"),
        "{msg}"
    );
    assert!(check_kernel_params("unary.wgsl", "main", 4).is_ok());
    // Kernels that read their parameters as an array of words (lift.wgsl) are checked
    // against the Params struct they unpack: 14 words, in a binding of 4 vec4s.
    assert!(check_kernel_params("lift.wgsl", "main", 56).is_ok());
    let err = check_kernel_params("lift.wgsl", "main", 60).unwrap_err();
    assert!(
        matches!(err, PipelineError::ParamsSize { wgsl: 56, .. }),
        "{err}"
    );
    // The padded upload must cover a binding larger than the struct.
    let layout = ParamsLayout {
        struct_bytes: 20,
        binding_bytes: 64,
    };
    let err = check_params("x.wgsl", "main", Some(layout), 20).unwrap_err();
    assert!(err.to_string().contains("fill 32 bytes"), "{err}");
    // A shader without a uniform at binding 0 has no parameters to match.
    let err = check_params("x.wgsl", "main", None, 4).unwrap_err();
    assert!(matches!(err, PipelineError::NoParams { .. }), "{err}");
}
