//! Launch resolution for the GPU executor, pure: every node's launches in execution
//! order, each with its dispatch grid and the bindings its pipeline variant stores as
//! f16, checked against what the device offers.

use super::{Graph, GraphError, ValueId};
use crate::gpu::shaders;
use crate::gpu::GpuContext;
use crate::ops::launch::{Bind, DeviceCaps, Launch, TensorDesc, SCRATCH_TEXTURES, WORKGROUP_SIZE};
use crate::ops::{op_err, OpError};
use crate::tensor::DType;

/// What launch resolution needs to know of the device.
#[derive(Clone, Copy, Debug)]
pub struct DeviceLimits {
    /// Kernel variants the device runs.
    pub caps: DeviceCaps,
    /// Workgroups along one dispatch dimension.
    pub max_workgroups: u32,
    /// f16 in shaders (the f16 storage mode).
    pub shader_f16: bool,
}

impl DeviceLimits {
    pub fn of(ctx: &GpuContext) -> Self {
        Self {
            caps: ctx.caps(),
            max_workgroups: ctx.limits.max_compute_workgroups_per_dimension,
            shader_f16: ctx.features.contains(wgpu::Features::SHADER_F16),
        }
    }
}

/// One launch ready for its pipeline and bind group.
#[derive(Clone, Debug)]
pub struct Resolved {
    pub launch: Launch,
    /// Workgroups along x and y.
    pub groups: (u32, u32),
    /// The `#dtype` bindings bound to f16 tensors (the pipeline variant).
    pub half: Vec<u32>,
}

/// The launches of one node.
#[derive(Clone, Debug)]
pub struct NodeLaunches {
    pub node: usize,
    pub launches: Vec<Resolved>,
    pub flops: u64,
}

/// For each scratch texture ([`crate::ops::launch::ScratchTex`]), the most texels any
/// of `nodes`' launches uses of it (`Bind::Scratch`), or `None` if none binds it: what
/// the executor's textures must hold.
pub fn scratch_texels<'a>(
    nodes: impl IntoIterator<Item = &'a NodeLaunches>,
) -> [Option<u64>; SCRATCH_TEXTURES] {
    let mut most = [None; SCRATCH_TEXTURES];
    for b in nodes
        .into_iter()
        .flat_map(|nl| &nl.launches)
        .flat_map(|r| &r.launch.binds)
    {
        if let Bind::Scratch { tex, texels, .. } = b {
            let m: &mut Option<u64> = &mut most[*tex as usize];
            *m = Some(m.unwrap_or(0).max(*texels));
        }
    }
    most
}

/// The workgroup grid of a launch of `threads` threads: up to `max_dim` workgroups
/// along x, the rest in rows along y (shaders/common.wgsl `thread_id` undoes it);
/// `None` for a launch with no threads, an error past `max_dim` rows.
pub fn grid(threads: u64, max_dim: u32) -> Result<Option<(u32, u32)>, OpError> {
    let groups = threads.div_ceil(WORKGROUP_SIZE as u64);
    if groups == 0 {
        return Ok(None);
    }
    let gx = groups.min(max_dim as u64);
    let gy = groups.div_ceil(gx);
    if gy > max_dim as u64 {
        return op_err(format!("{threads} threads is too many for one launch"));
    }
    Ok(Some((gx as u32, gy as u32)))
}

/// The bindings of launch `l` that hold f16 tensors, checked against the `#dtype`
/// bindings of its shader: an f16 tensor where a kernel reads f32 is a graph bug.
pub fn half_bindings(
    l: &Launch,
    inputs: &[ValueId],
    outputs: &[ValueId],
    descs: &[TensorDesc],
) -> Result<Vec<u32>, OpError> {
    let mut half = Vec::new();
    for (i, b) in l.binds.iter().enumerate() {
        let v = match b {
            Bind::Input { input, .. } => inputs[*input],
            Bind::Output { output, .. } => outputs[*output],
            Bind::Const(_) | Bind::Scratch { .. } => continue,
        };
        if descs[v.0].dtype == DType::F16 {
            half.push(i as u32 + 1);
        }
    }
    if !half.is_empty() {
        let generic = shaders::dtype_bindings(l.shader).map_err(|e| OpError(e.to_string()))?;
        if let Some(b) = half.iter().find(|b| !generic.contains(b)) {
            return op_err(format!(
                "{}: binding {b} holds an f16 tensor but the kernel reads it as f32",
                l.shader
            ));
        }
    }
    Ok(half)
}

/// The launches of every node of `graph` in `order`, its values stored as `descs`.
pub fn resolve(
    graph: &Graph,
    order: &[usize],
    descs: &[TensorDesc],
    limits: DeviceLimits,
) -> Result<Vec<NodeLaunches>, GraphError> {
    order
        .iter()
        .map(|&n| {
            let node = &graph.nodes[n];
            let err = |source: OpError| GraphError::Op {
                node: node.name.clone(),
                source,
            };
            let ins: Vec<TensorDesc> = node.inputs.iter().map(|v| descs[v.0].clone()).collect();
            let outs: Vec<TensorDesc> = node.outputs.iter().map(|v| descs[v.0].clone()).collect();
            let mut launches = Vec::new();
            for launch in node.op.launches(&ins, &outs, limits.caps).map_err(err)? {
                let Some(groups) = grid(launch.threads, limits.max_workgroups).map_err(err)? else {
                    continue;
                };
                let half =
                    half_bindings(&launch, &node.inputs, &node.outputs, descs).map_err(err)?;
                if !half.is_empty() && !limits.shader_f16 {
                    return Err(err(OpError(
                        "f16 storage needs an adapter with SHADER_F16 (use --precision f32)".into(),
                    )));
                }
                launches.push(Resolved {
                    launch,
                    groups,
                    half,
                });
            }
            let in_shapes: Vec<&[usize]> = ins.iter().map(|d| d.shape.as_slice()).collect();
            let out_shapes: Vec<&[usize]> = outs.iter().map(|d| d.shape.as_slice()).collect();
            Ok(NodeLaunches {
                node: n,
                launches,
                flops: node.op.flops(&in_shapes, &out_shapes),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::storage;
    use crate::ops::reduce::Softmax;

    #[test]
    fn grids_spread_over_rows_of_workgroups() {
        assert_eq!(grid(0, 65535).unwrap(), None);
        assert_eq!(grid(1, 65535).unwrap(), Some((1, 1)));
        assert_eq!(grid(64 * 5 + 1, 65535).unwrap(), Some((6, 1)));
        // 70000 workgroups: one full row and a second one.
        assert_eq!(grid(64 * 70_000, 65535).unwrap(), Some((65535, 2)));
        assert_eq!(grid(64 * 12, 4).unwrap(), Some((4, 3)));
        let err = grid(64 * 17, 4).unwrap_err().to_string();
        assert!(err.contains("1088 threads is too many"), "{err}");
    }

    #[test]
    fn f16_tensors_go_only_where_a_kernel_takes_them() {
        let mut g = Graph::new();
        let x = g.input("x", &[3, 8], DType::F16);
        let y = g.add("softmax", Softmax, &[x]).unwrap();
        g.output(y);
        let order = g.topo_order().unwrap();
        let descs = storage::describe(&g, 1 << 20).unwrap();
        let limits = DeviceLimits {
            caps: DeviceCaps::default(),
            max_workgroups: 65535,
            shader_f16: true,
        };
        let steps = resolve(&g, &order, &descs, limits).unwrap();
        assert_eq!(steps[0].launches[0].half, vec![1, 2]);
        assert_eq!(steps[0].launches[0].groups, (1, 1));
        let err = resolve(
            &g,
            &order,
            &descs,
            DeviceLimits {
                shader_f16: false,
                ..limits
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("\"softmax\"") && err.contains("SHADER_F16"),
            "{err}"
        );
        // A launch that binds the f16 tensor where its kernel reads f32.
        let wrong = Launch::new("unary.wgsl", "main", &1u32)
            .bind(Bind::Input { input: 0, part: 0 })
            .bind(Bind::Output { output: 0, part: 0 });
        let err = half_bindings(&wrong, &[x], &[y], &descs)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unary.wgsl: binding 1 holds an f16 tensor"),
            "{err}"
        );
    }
}
