//! The stage of SPEC §4 a graph node belongs to, from its name (module path).

/// Stage names in network order, as `sphere bench` and the reference profiler print them.
pub const STAGES: [&str; 7] = [
    "image encoder",
    "lifting",
    "depth branch + fuse",
    "voxel branch",
    "TPV branch + aggregation",
    "similarity, top-K, MLP_GS",
    "SH expansion + splatting + head",
];

/// Position of a node's stage in [`STAGES`].
pub fn stage_index(node: &str) -> usize {
    let stage = stage_of(node);
    STAGES
        .iter()
        .position(|s| *s == stage)
        .unwrap_or(STAGES.len() - 1)
}

pub fn stage_of(node: &str) -> &'static str {
    let first = node.split('.').next().unwrap_or(node);
    match first {
        "image" => STAGES[0],
        "lift" if node == "lift" => STAGES[1],
        "lift" | "depth" => STAGES[2],
        "voxel" => STAGES[3],
        "tpv" => STAGES[4],
        "sgi" | "gs" => STAGES[5],
        _ => STAGES[6],
    }
}
