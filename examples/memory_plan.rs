//! Where a config's planned device memory goes, without a device: `cargo run --release
//! --example memory_plan -- CONFIG [f32|f16]` builds the engine's two graphs on random
//! weights, plans them as the GPU executor does (128 MiB bindings, in-place outputs,
//! the two graphs sharing their buffers) and prints the total, each graph's slots and
//! the values live at the scene graph's peak, and the weights by node.
use std::collections::HashSet;
use std::sync::Arc;

use sphere::graph::dispatch::{self, DeviceLimits};
use sphere::graph::{planner, storage, Graph, ValueKind};
use sphere::model::engine::model_graphs;
use sphere::model::random::random_weights;
use sphere::model::{Config, EngineOptions, Precision};
use sphere::ops::launch::{scratch_texture_texels, Bind, DeviceCaps, SCRATCH_TEXTURES};

const MIB: f64 = 1048576.0;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cfg = Config::named(args.first().map_or("full", |s| s.as_str())).expect("a config");
    let precision = match args.get(1).map(|s| s.as_str()) {
        Some("f16") => Precision::F16,
        _ => Precision::F32,
    };
    let weights = random_weights(&cfg, 1);
    let options = EngineOptions {
        precision,
        with_gaussians: true,
        ..Default::default()
    };
    let graphs = model_graphs(&cfg, &weights, options).expect("graphs");
    let mut plans = Vec::new();
    let mut weight_bytes = 0;
    let mut scratch_texels = [None; SCRATCH_TEXTURES];
    for (name, graph) in [("image", &graphs.image), ("scene", &graphs.scene)] {
        let order = graph.topo_order().unwrap();
        let mut descs = storage::describe(graph, 128 << 20).unwrap();
        storage::mark_in_place(graph, &order, &mut descs);
        let plan = storage::plan(graph, &order, &descs);
        let slots: Vec<String> = plan
            .slot_bytes
            .iter()
            .map(|&b| format!("{:.1}", b as f64 / MIB))
            .collect();
        println!(
            "{name}: {:.1} MiB planned in slots of {} MiB",
            plan.planned_bytes() as f64 / MIB,
            slots.join(", ")
        );
        if name == "scene" {
            print_peak(graph, &order, &plan);
        }
        let (consts, texels) = const_bytes(graph, &order, &descs);
        for (most, t) in scratch_texels.iter_mut().zip(texels) {
            *most = (*most).max(t);
        }
        weight_bytes += consts.iter().map(|c| c.0).sum::<u64>();
        let top: Vec<String> = consts
            .iter()
            .take(6)
            .map(|(b, n)| format!("{n} {:.1}", *b as f64 / MIB))
            .collect();
        println!("  largest weights (MiB): {}", top.join(", "));
        plans.push(plan);
    }
    let shared = planner::share(&plans.iter().collect::<Vec<_>>());
    // The executor's scratch textures (Bind::Scratch), whole rows of SCRATCH_WIDTH texels.
    let scratch: u64 = scratch_texels
        .iter()
        .flatten()
        .map(|&t| scratch_texture_texels(t) * 16)
        .sum();
    let activations = shared.total() + scratch;
    println!(
        "activations {:.1} MiB (shared by both graphs; {:.1} MiB of them the scratch \
         textures), weights {:.1} MiB, total {:.1} MiB",
        activations as f64 / MIB,
        scratch as f64 / MIB,
        weight_bytes as f64 / MIB,
        (activations + weight_bytes) as f64 / MIB
    );
}

/// The values live at the step with the most live bytes (in-place outputs counted once).
fn print_peak(graph: &Graph, order: &[usize], plan: &planner::MemoryPlan) {
    let live = |s: i64| {
        let mut seen = HashSet::new();
        plan.requests
            .iter()
            .enumerate()
            .filter(|(i, r)| r.first <= s && s <= r.last && seen.insert((plan.slot_of[*i], r.part)))
            .map(|(_, r)| r)
            .collect::<Vec<_>>()
    };
    let bytes = |s: i64| live(s).iter().map(|r| r.bytes).sum::<u64>();
    let peak = (0..order.len() as i64).max_by_key(|&s| bytes(s)).unwrap();
    println!(
        "  peak {:.1} MiB live at {}:",
        bytes(peak) as f64 / MIB,
        graph.nodes[order[peak as usize]].name
    );
    let mut at = live(peak);
    at.sort_by_key(|r| std::cmp::Reverse(r.bytes));
    for r in at.iter().filter(|r| r.bytes >= 1 << 20) {
        let v = graph.value(r.value);
        println!(
            "    {:6.1} MiB {} {:?} {:?}",
            r.bytes as f64 / MIB,
            v.name,
            v.shape,
            v.dtype
        );
    }
}

/// Device bytes of the ops' constant data (weights re-laid out for the kernels), by
/// node, largest first, and the most scratch-texture texels a launch uses.
fn const_bytes(
    graph: &Graph,
    order: &[usize],
    descs: &[sphere::ops::launch::TensorDesc],
) -> (Vec<(u64, String)>, [Option<u64>; SCRATCH_TEXTURES]) {
    let limits = DeviceLimits {
        caps: DeviceCaps::with_subgroups(8),
        max_workgroups: 65535,
        shader_f16: true,
    };
    let steps = dispatch::resolve(graph, order, descs, limits).unwrap();
    let mut seen = HashSet::new();
    let mut per: Vec<(u64, String)> = steps
        .iter()
        .map(|st| {
            let bytes = st
                .launches
                .iter()
                .flat_map(|r| &r.launch.binds)
                .filter_map(|b| match b {
                    Bind::Const(a) if seen.insert(Arc::as_ptr(a) as usize) => Some(a.len() as u64),
                    _ => None,
                })
                .sum();
            (bytes, graph.nodes[st.node].name.clone())
        })
        .collect();
    let graph_consts: u64 = graph
        .values
        .iter()
        .filter(|v| matches!(v.kind, ValueKind::Const(_)))
        .map(|v| v.bytes())
        .sum();
    per.push((graph_consts, "(graph constants)".into()));
    per.sort_by_key(|p| std::cmp::Reverse(p.0));
    let texels = dispatch::scratch_texels(&steps);
    (per, texels)
}
