//! The GPU executor: plans buffers once, builds every bind group once, and replays
//! the whole graph as one command stream per run (one compute pass per node, with
//! timestamp queries around it when the adapter supports them).

use std::collections::HashMap;
use std::sync::{mpsc, Arc};

use wgpu::util::DeviceExt;

use super::planner::{self, MemoryPlan};
use super::profile::{NodeTime, Profile};
use super::{Graph, GraphError, ValueId, ValueKind};
use crate::gpu::{shaders, GpuContext, GpuError};
use crate::ops::launch::{split_rows, uniform_bytes, Bind, Launch, TensorDesc, WORKGROUP_SIZE};
use crate::ops::OpError;
use crate::tensor::{DType, HostTensor};

/// wgpu allows at most this many queries in one query set.
const MAX_QUERIES_PER_SET: usize = 4096;

struct Dispatch {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind_group: wgpu::BindGroup,
    groups: (u32, u32),
}

struct Step {
    node: usize,
    dispatches: Vec<Dispatch>,
    flops: u64,
}

/// Where the data of one part of a value lives.
#[derive(Clone, Copy)]
enum Loc {
    Slot(usize),
    Const(usize),
}

struct Timestamps {
    sets: Vec<wgpu::QuerySet>,
    resolve: Vec<wgpu::Buffer>,
    readback: Vec<wgpu::Buffer>,
}

pub struct GpuExecutor {
    ctx: Arc<GpuContext>,
    graph: Graph,
    descs: Vec<TensorDesc>,
    plan: MemoryPlan,
    slots: Vec<wgpu::Buffer>,
    consts: Vec<wgpu::Buffer>,
    const_bytes: u64,
    locs: HashMap<(ValueId, usize), Loc>,
    steps: Vec<Step>,
    readback: Vec<(ValueId, Vec<wgpu::Buffer>)>,
    timestamps: Option<Timestamps>,
    poison: Option<u32>,
    profile: Option<Profile>,
}

fn part_bytes(d: &TensorDesc, part: usize) -> u64 {
    let n = d.parts[part].len() * d.row_len();
    ((n * d.dtype.size()) as u64).div_ceil(4).max(1) * 4
}

/// The bindings of a launch that hold f16 tensors, checked against the `#dtype`
/// bindings of its shader: an f16 tensor where a kernel reads f32 is a graph bug.
fn half_bindings(
    l: &Launch,
    inputs: &[ValueId],
    outputs: &[ValueId],
    descs: &[TensorDesc],
) -> Result<Vec<u32>, String> {
    let mut half = Vec::new();
    for (i, b) in l.binds.iter().enumerate() {
        let v = match b {
            Bind::Input { input, .. } => inputs[*input],
            Bind::Output { output, .. } => outputs[*output],
            Bind::Const(_) => continue,
        };
        if descs[v.0].dtype == DType::F16 {
            half.push(i as u32 + 1);
        }
    }
    if !half.is_empty() {
        let generic = shaders::dtype_bindings(l.shader).map_err(|e| e.to_string())?;
        if let Some(b) = half.iter().find(|b| !generic.contains(b)) {
            return Err(format!(
                "{}: binding {b} holds an f16 tensor but the kernel reads it as f32",
                l.shader
            ));
        }
    }
    Ok(half)
}

fn op_error(graph: &Graph, node: usize, msg: impl Into<String>) -> GraphError {
    GraphError::Op {
        node: graph.nodes[node].name.clone(),
        source: OpError(msg.into()),
    }
}

impl GpuExecutor {
    /// Plans, allocates and records everything a run needs. Device errors (out of
    /// memory, validation, a lost device) come back as errors, not panics.
    pub fn new(ctx: &Arc<GpuContext>, graph: Graph) -> Result<Self, GraphError> {
        let mut inner = None;
        let result = ctx.scoped(|| {
            inner = Some(Self::build(ctx, graph));
            Ok(())
        });
        match (result, inner) {
            (Err(e), _) => Err(GraphError::Gpu(e)),
            (Ok(()), Some(r)) => r,
            (Ok(()), None) => unreachable!("build ran"),
        }
    }

    fn build(ctx: &Arc<GpuContext>, graph: Graph) -> Result<Self, GraphError> {
        let order = graph.topo_order()?;
        let device = &ctx.device;
        let max_binding = ctx.max_binding();

        let mut descs = Vec::with_capacity(graph.values.len());
        for v in &graph.values {
            let parts = split_rows(&v.shape, v.dtype, max_binding).ok_or_else(|| {
                GraphError::Gpu(GpuError::Validation(format!(
                    "value {:?} of shape {:?}: one row along its first axis exceeds the \
                     device's largest storage binding ({max_binding} bytes)",
                    v.name, v.shape
                )))
            })?;
            descs.push(TensorDesc {
                shape: v.shape.clone(),
                dtype: v.dtype,
                parts,
            });
        }

        let plan = planner::plan(&graph, &order, |v| {
            (0..descs[v.0].parts.len())
                .map(|p| part_bytes(&descs[v.0], p))
                .collect()
        });
        // Refuse what the device cannot hold before allocating anything: wgpu would
        // otherwise report it as an uncaptured error (a panic).
        let total: u64 = plan.planned_bytes();
        if let Some(&big) = plan.slot_bytes.iter().max() {
            if big > ctx.limits.max_buffer_size {
                return Err(GraphError::Gpu(GpuError::Validation(format!(
                    "a buffer of {big} bytes exceeds the device's max_buffer_size of {} bytes",
                    ctx.limits.max_buffer_size
                ))));
            }
        }
        if let Some(budget) = ctx.memory_budget {
            if total > budget {
                return Err(GraphError::Gpu(GpuError::Validation(format!(
                    "the graph needs {total} bytes of activations, more than the {budget} bytes \
                     allowed (GpuOptions::memory_budget / SPHERE_MAX_DEVICE_BYTES)"
                ))));
            }
        }
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC;
        let slots: Vec<wgpu::Buffer> = plan
            .slot_bytes
            .iter()
            .enumerate()
            .map(|(i, &size)| {
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(&format!("slot{i}")),
                    size,
                    usage,
                    mapped_at_creation: false,
                })
            })
            .collect();
        let mut locs = HashMap::new();
        for (r, req) in plan.requests.iter().enumerate() {
            locs.insert((req.value, req.part), Loc::Slot(plan.slot_of[r]));
        }

        // Constant values of the graph, uploaded part by part.
        let mut consts = Vec::new();
        let mut const_bytes = 0u64;
        for (i, v) in graph.values.iter().enumerate() {
            if let ValueKind::Const(t) = &v.kind {
                let bytes = t.to_bytes();
                let d = &descs[i];
                let row = d.row_len() * d.dtype.size();
                for (p, rows) in d.parts.iter().enumerate() {
                    let mut chunk = bytes[rows.start * row..rows.end * row].to_vec();
                    chunk.resize(part_bytes(d, p) as usize, 0);
                    const_bytes += chunk.len() as u64;
                    consts.push(upload(device, &v.name, &chunk));
                    locs.insert((ValueId(i), p), Loc::Const(consts.len() - 1));
                }
            }
        }

        // Launches of every node, resolved to buffers and bind groups.
        // Ops share constant data between their launches by cloning one Arc; dedupe by
        // pointer, keeping every Arc alive until the build ends so no address is reused.
        let mut op_consts: HashMap<*const Vec<u8>, usize> = HashMap::new();
        let mut keep_alive: Vec<Arc<Vec<u8>>> = Vec::new();
        let mut steps = Vec::with_capacity(order.len());
        for &n in &order {
            let node = &graph.nodes[n];
            let ins: Vec<TensorDesc> = node.inputs.iter().map(|v| descs[v.0].clone()).collect();
            let outs: Vec<TensorDesc> = node.outputs.iter().map(|v| descs[v.0].clone()).collect();
            let launches = node
                .op
                .launches(&ins, &outs, ctx.caps())
                .map_err(|source| GraphError::Op {
                    node: node.name.clone(),
                    source,
                })?;
            let mut dispatches = Vec::new();
            for l in launches {
                let groups64 = l.threads.div_ceil(WORKGROUP_SIZE as u64);
                if groups64 == 0 {
                    continue;
                }
                let max_dim = ctx.limits.max_compute_workgroups_per_dimension as u64;
                let gx = groups64.min(max_dim);
                let gy = groups64.div_ceil(gx);
                if gy > max_dim {
                    return Err(op_error(
                        &graph,
                        n,
                        format!("{} threads is too many for one launch", l.threads),
                    ));
                }
                let half = half_bindings(&l, &node.inputs, &node.outputs, &descs)
                    .map_err(|e| op_error(&graph, n, e))?;
                if !half.is_empty() && !ctx.features.contains(wgpu::Features::SHADER_F16) {
                    return Err(op_error(
                        &graph,
                        n,
                        "f16 storage needs an adapter with SHADER_F16 (use --precision f32)",
                    ));
                }
                let kernel = ctx
                    .pipelines
                    .get(
                        device,
                        l.shader,
                        l.entry,
                        &l.constants,
                        &half,
                        l.params.len(),
                    )
                    .map_err(|e| op_error(&graph, n, e.to_string()))?;
                let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("params"),
                    contents: &uniform_bytes(&l.params),
                    usage: wgpu::BufferUsages::UNIFORM,
                });
                let mut resources: Vec<(Loc, u64)> = Vec::new();
                for (bi, b) in l.binds.iter().enumerate() {
                    let (buffer_loc, size) = match b {
                        Bind::Input { input, part } => {
                            let v = node.inputs[*input];
                            (locs[&(v, *part)], part_bytes(&descs[v.0], *part))
                        }
                        Bind::Output { output, part } => {
                            let v = node.outputs[*output];
                            (locs[&(v, *part)], part_bytes(&descs[v.0], *part))
                        }
                        Bind::Const(data) => {
                            let key = Arc::as_ptr(data);
                            keep_alive.push(data.clone());
                            let idx = *op_consts.entry(key).or_insert_with(|| {
                                let mut bytes = (**data).clone();
                                bytes.resize(bytes.len().div_ceil(16).max(1) * 16, 0);
                                const_bytes += bytes.len() as u64;
                                consts.push(upload(device, &node.name, &bytes));
                                consts.len() - 1
                            });
                            (Loc::Const(idx), consts[idx].size())
                        }
                    };
                    let limit = if kernel.uniform_bindings.contains(&(bi as u32 + 1)) {
                        ctx.limits.max_uniform_buffer_binding_size
                    } else {
                        max_binding
                    };
                    if size > limit {
                        return Err(op_error(
                            &graph,
                            n,
                            format!(
                                "a binding of {size} bytes exceeds the device limit of {limit}"
                            ),
                        ));
                    }
                    resources.push((buffer_loc, size));
                }
                let mut entries = vec![wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                }];
                for (i, (loc, size)) in resources.iter().enumerate() {
                    let buffer = match *loc {
                        Loc::Slot(s) => &slots[s],
                        Loc::Const(c) => &consts[c],
                    };
                    entries.push(wgpu::BindGroupEntry {
                        binding: i as u32 + 1,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                            buffer,
                            offset: 0,
                            size: std::num::NonZeroU64::new(*size),
                        }),
                    });
                }
                let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(&node.name),
                    layout: &kernel.layout,
                    entries: &entries,
                });
                dispatches.push(Dispatch {
                    pipeline: kernel.pipeline,
                    bind_group,
                    groups: (gx as u32, gy as u32),
                });
            }
            let in_shapes: Vec<&[usize]> = ins.iter().map(|d| d.shape.as_slice()).collect();
            let out_shapes: Vec<&[usize]> = outs.iter().map(|d| d.shape.as_slice()).collect();
            steps.push(Step {
                node: n,
                dispatches,
                flops: node.op.flops(&in_shapes, &out_shapes),
            });
        }

        let readback = graph
            .outputs
            .iter()
            .map(|&v| {
                let d = &descs[v.0];
                let bufs = (0..d.parts.len())
                    .map(|p| {
                        device.create_buffer(&wgpu::BufferDescriptor {
                            label: Some("readback"),
                            size: part_bytes(d, p),
                            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                            mapped_at_creation: false,
                        })
                    })
                    .collect();
                (v, bufs)
            })
            .collect();

        let timestamps = ctx
            .has_timestamps()
            .then(|| make_timestamps(device, steps.len()));
        Ok(Self {
            ctx: ctx.clone(),
            graph,
            descs,
            plan,
            slots,
            consts,
            const_bytes,
            locs,
            steps,
            readback,
            timestamps,
            poison: None,
            profile: None,
        })
    }

    /// Fill every activation buffer with this bit pattern before each run, so a kernel
    /// that skips an element shows up in tests.
    pub fn set_poison(&mut self, bits: Option<u32>) {
        self.poison = bits;
    }

    /// Turns per-node timestamps off (one compute pass for the whole run) or back on.
    pub fn set_profiling(&mut self, on: bool) {
        if !on {
            self.timestamps = None;
        } else if self.timestamps.is_none() && self.ctx.has_timestamps() {
            self.timestamps = Some(make_timestamps(&self.ctx.device, self.steps.len()));
        }
    }

    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    pub fn memory_plan(&self) -> &MemoryPlan {
        &self.plan
    }

    /// Bytes of constants (weights) on the device.
    pub fn const_bytes(&self) -> u64 {
        self.const_bytes
    }

    /// Number of dispatches one run records.
    pub fn dispatch_count(&self) -> usize {
        self.steps.iter().map(|s| s.dispatches.len()).sum()
    }

    pub fn profile(&self) -> Option<&Profile> {
        self.profile.as_ref()
    }

    fn buffer(&self, v: ValueId, part: usize) -> &wgpu::Buffer {
        match self.locs[&(v, part)] {
            Loc::Slot(s) => &self.slots[s],
            Loc::Const(c) => &self.consts[c],
        }
    }

    /// Runs the graph once; returns its outputs in `graph.outputs` order.
    pub fn run(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        let inputs = self.graph.check_inputs(inputs)?;
        let ctx = self.ctx.clone();
        let mut out = None;
        ctx.scoped(|| {
            out = Some(self.run_scoped(&inputs));
            Ok(())
        })
        .map_err(GraphError::Gpu)?;
        out.expect("run ran")
    }

    fn run_scoped(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        let queue = &self.ctx.queue;
        if let Some(bits) = self.poison {
            for slot in &self.slots {
                let words = vec![bits; (slot.size() / 4) as usize];
                queue.write_buffer(slot, 0, bytemuck::cast_slice(&words));
            }
        }
        for (id, t) in inputs {
            let id = *id;
            let d = &self.descs[id.0];
            let bytes = t.to_bytes();
            let row = d.row_len() * d.dtype.size();
            for (p, rows) in d.parts.iter().enumerate() {
                let mut chunk = bytes[rows.start * row..rows.end * row].to_vec();
                chunk.resize(part_bytes(d, p) as usize, 0);
                queue.write_buffer(self.buffer(id, p), 0, &chunk);
            }
        }

        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("run") });
        match &self.timestamps {
            Some(ts) => {
                for (i, step) in self.steps.iter().enumerate() {
                    let set = &ts.sets[i * 2 / MAX_QUERIES_PER_SET];
                    let q = ((i * 2) % MAX_QUERIES_PER_SET) as u32;
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some(&self.graph.nodes[step.node].name),
                        timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                            query_set: set,
                            beginning_of_pass_write_index: Some(q),
                            end_of_pass_write_index: Some(q + 1),
                        }),
                    });
                    record(&mut pass, step);
                }
                for (k, set) in ts.sets.iter().enumerate() {
                    let count =
                        (self.steps.len() * 2 - k * MAX_QUERIES_PER_SET).min(MAX_QUERIES_PER_SET);
                    encoder.resolve_query_set(set, 0..count as u32, &ts.resolve[k], 0);
                    encoder.copy_buffer_to_buffer(
                        &ts.resolve[k],
                        0,
                        &ts.readback[k],
                        0,
                        ts.resolve[k].size(),
                    );
                }
            }
            None => {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("graph"),
                    timestamp_writes: None,
                });
                for step in &self.steps {
                    record(&mut pass, step);
                }
            }
        }
        for (v, bufs) in &self.readback {
            for (p, dst) in bufs.iter().enumerate() {
                encoder.copy_buffer_to_buffer(self.buffer(*v, p), 0, dst, 0, dst.size());
            }
        }
        queue.submit([encoder.finish()]);

        let mut to_map: Vec<&wgpu::Buffer> = self.readback.iter().flat_map(|(_, b)| b).collect();
        if let Some(ts) = &self.timestamps {
            to_map.extend(ts.readback.iter());
        }
        let mapped = map_all(&self.ctx.device, &to_map)?;

        let mut outputs = Vec::new();
        let mut next = 0;
        for (v, bufs) in &self.readback {
            let d = &self.descs[v.0];
            let mut bytes = Vec::new();
            for (p, _) in bufs.iter().enumerate() {
                let n = d.parts[p].len() * d.row_len() * d.dtype.size();
                bytes.extend_from_slice(&mapped[next][..n]);
                next += 1;
            }
            outputs.push(HostTensor::from_bytes(&d.shape, d.dtype, &bytes));
        }
        if self.timestamps.is_some() {
            let ticks: Vec<u64> = mapped[next..]
                .iter()
                .flat_map(|b| bytemuck::pod_collect_to_vec::<u8, u64>(b))
                .collect();
            let period = self.ctx.queue.get_timestamp_period() as f64;
            let nodes = self
                .steps
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let node = &self.graph.nodes[s.node];
                    let dt = ticks[2 * i + 1].saturating_sub(ticks[2 * i]);
                    NodeTime {
                        name: node.name.clone(),
                        kind: node.op.kind(),
                        seconds: dt as f64 * period * 1e-9,
                        flops: s.flops,
                    }
                })
                .collect();
            self.profile = Some(Profile {
                nodes,
                source: "gpu timestamps",
            });
        }
        Ok(outputs)
    }
}

fn record(pass: &mut wgpu::ComputePass<'_>, step: &Step) {
    for d in &step.dispatches {
        pass.set_pipeline(&d.pipeline);
        pass.set_bind_group(0, &d.bind_group, &[]);
        pass.dispatch_workgroups(d.groups.0, d.groups.1, 1);
    }
}

fn upload(device: &wgpu::Device, label: &str, bytes: &[u8]) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytes,
        // Some kernels read their constants as a uniform array (conv_tiled.wgsl).
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::UNIFORM
            | wgpu::BufferUsages::COPY_SRC,
    })
}

fn make_timestamps(device: &wgpu::Device, steps: usize) -> Timestamps {
    let total = (steps * 2).max(2);
    let mut ts = Timestamps {
        sets: Vec::new(),
        resolve: Vec::new(),
        readback: Vec::new(),
    };
    for start in (0..total).step_by(MAX_QUERIES_PER_SET) {
        let count = (total - start).min(MAX_QUERIES_PER_SET);
        ts.sets
            .push(device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("node times"),
                ty: wgpu::QueryType::Timestamp,
                count: count as u32,
            }));
        ts.resolve
            .push(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: count as u64 * 8,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }));
        ts.readback
            .push(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps readback"),
                size: count as u64 * 8,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
    }
    ts
}

/// Maps buffers for reading, waits, and copies their contents out.
fn map_all(device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> Result<Vec<Vec<u8>>, GpuError> {
    let (tx, rx) = mpsc::channel();
    for (i, b) in buffers.iter().enumerate() {
        let tx = tx.clone();
        b.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send((i, r));
        });
    }
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| GpuError::Readback(e.to_string()))?;
    for _ in buffers {
        let (_, r) = rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?;
        r.map_err(|e| GpuError::Readback(e.to_string()))?;
    }
    let mut out = Vec::with_capacity(buffers.len());
    for b in buffers {
        {
            let view = b
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::Readback(format!("{e:?}")))?;
            out.push(view.to_vec());
        }
        b.unmap();
    }
    Ok(out)
}
