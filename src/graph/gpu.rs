//! The GPU executor: plans buffers once, builds every bind group once, and replays
//! the whole graph as one command stream per run (one compute pass per node, with
//! timestamp queries around it when the adapter supports them).
//!
//! Building is four pieces, each its own module: storage planning (`storage`, pure),
//! launch resolution (`dispatch`, pure), buffers and bind groups (`bind`) and GPU
//! timing (`profile::GpuTimer`).

use std::sync::{Arc, Mutex};

use super::bind::{Binder, Buffers, ScratchTexture, Scratches, SlotArena};
use super::dispatch::{self, DeviceLimits};
use super::planner::{self, MemoryPlan};
use super::profile::{add_launches, pass_seconds, GpuTimer, LaunchTime, NodeTime, Profile};
use super::storage::{self, part_of};
use super::{Graph, GraphError, ValueId};
use crate::gpu::{GpuContext, GpuError};
use crate::ops::launch::TensorDesc;
use crate::ops::OpError;
use crate::tensor::HostTensor;

struct Dispatch {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind_group: wgpu::BindGroup,
    groups: (u32, u32),
    /// "shader:entry", for per-launch profiles.
    kernel: String,
}

struct Step {
    node: usize,
    dispatches: Vec<Dispatch>,
    flops: u64,
}

pub struct GpuExecutor {
    ctx: Arc<GpuContext>,
    graph: Graph,
    descs: Vec<TensorDesc>,
    plan: MemoryPlan,
    /// The activation buffers, this executor's own or shared ([`GpuExecutor::new_sharing`]).
    arena: Arc<SlotArena>,
    buffers: Buffers,
    steps: Vec<Step>,
    readback: Vec<(ValueId, Vec<wgpu::Buffer>)>,
    timer: Option<GpuTimer>,
    poison: Option<u32>,
    profile: Option<Profile>,
    /// Profile runs time each node on the host instead of by GPU timestamps: native
    /// builds on a software adapter (see `run_scoped`).
    host_timed: bool,
    /// Profile runs also time every launch alone ([`GpuExecutor::set_launch_timing`]).
    launch_timing: bool,
}

impl GpuExecutor {
    /// Plans, allocates and records everything a run needs. Device errors (out of
    /// memory, validation, a lost device) come back as errors, not panics.
    pub fn new(ctx: &Arc<GpuContext>, graph: Graph) -> Result<Self, GraphError> {
        let mut one = Self::new_sharing(ctx, vec![graph])?;
        Ok(one.pop().expect("one graph, one executor"))
    }

    /// Executors for graphs that are run one after another, never interleaved (each
    /// run reads back its outputs before the next starts, as the engine's image
    /// encoder and scene graph do): their activations share one set of buffers
    /// ([`planner::share`]), so the device holds the larger plan, not both. Nothing
    /// an executor leaves in its buffers survives another's run; a run's inputs are
    /// written at its start.
    pub fn new_sharing(ctx: &Arc<GpuContext>, graphs: Vec<Graph>) -> Result<Vec<Self>, GraphError> {
        let mut inner = None;
        let result = ctx.scoped(|| {
            inner = Some(Self::build_all(ctx, graphs));
            Ok(())
        });
        match (result, inner) {
            (Err(e), _) => Err(GraphError::Gpu(e)),
            (Ok(()), Some(r)) => r,
            (Ok(()), None) => unreachable!("build ran"),
        }
    }

    fn build_all(ctx: &Arc<GpuContext>, graphs: Vec<Graph>) -> Result<Vec<Self>, GraphError> {
        let mut planned = Vec::with_capacity(graphs.len());
        for graph in graphs {
            let order = graph.topo_order()?;
            let mut descs = storage::describe(&graph, ctx.max_binding())?;
            storage::mark_in_place(&graph, &order, &mut descs);
            let plan = storage::plan(&graph, &order, &descs);
            planned.push((graph, order, descs, plan));
        }
        let shared = planner::share(&planned.iter().map(|p| &p.3).collect::<Vec<_>>());
        let resolved = planned
            .iter()
            .map(|(graph, order, descs, _)| {
                dispatch::resolve(graph, order, descs, DeviceLimits::of(ctx))
            })
            .collect::<Result<Vec<_>, _>>()?;
        // Each scratch texture for the largest use any launch makes of it.
        let texels = dispatch::scratch_texels(resolved.iter().flatten());
        // Refuse what the device cannot hold before allocating anything.
        let mut wanted = shared.bytes.clone();
        wanted.extend(texels.iter().flatten().map(|t| t * 16));
        storage::check_fits(&wanted, ctx.limits.max_buffer_size, ctx.memory_budget)?;
        let mut scratch: Scratches = Default::default();
        for (s, t) in scratch.iter_mut().zip(texels) {
            *s = t
                .map(|t| ScratchTexture::new(&ctx.device, t))
                .transpose()
                .map_err(|source| GraphError::Op {
                    node: "scratch texture".into(),
                    source,
                })?;
        }
        let arena = Arc::new(SlotArena::new(&ctx.device, &shared.bytes, scratch));
        planned
            .into_iter()
            .zip(resolved)
            .zip(&shared.of_plan)
            .map(|(((graph, _, descs, plan), resolved), slots)| {
                Self::build(ctx, graph, descs, plan, resolved, arena.clone(), slots)
            })
            .collect()
    }

    fn build(
        ctx: &Arc<GpuContext>,
        graph: Graph,
        descs: Vec<TensorDesc>,
        plan: MemoryPlan,
        resolved: Vec<dispatch::NodeLaunches>,
        arena: Arc<SlotArena>,
        slots: &[usize],
    ) -> Result<Self, GraphError> {
        let device = &ctx.device;
        let slots = slots.iter().map(|&k| arena.buffers[k].clone()).collect();
        let mut buffers = Buffers::new(device, &graph, &descs, &plan, slots);
        let steps = Self::prepare(ctx, &graph, &descs, &mut buffers, &arena.scratch, resolved)?;
        let readback = graph
            .outputs
            .iter()
            .map(|&v| {
                let d = &descs[v.0];
                let bufs = (0..d.parts.len())
                    .map(|p| {
                        device.create_buffer(&wgpu::BufferDescriptor {
                            label: Some("readback"),
                            size: storage::part_bytes(d, p),
                            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                            mapped_at_creation: false,
                        })
                    })
                    .collect();
                (v, bufs)
            })
            .collect();
        let timer = ctx
            .has_timestamps()
            .then(|| GpuTimer::new(device, steps.len()));
        Ok(Self {
            ctx: ctx.clone(),
            graph,
            descs,
            plan,
            arena,
            buffers,
            steps,
            readback,
            timer,
            poison: None,
            profile: None,
            host_timed: cfg!(not(target_arch = "wasm32"))
                && crate::gpu::context::is_software(&ctx.info),
            launch_timing: false,
        })
    }

    /// The pipelines and bind groups of every resolved launch.
    fn prepare(
        ctx: &GpuContext,
        graph: &Graph,
        descs: &[TensorDesc],
        buffers: &mut Buffers,
        scratch: &Scratches,
        resolved: Vec<dispatch::NodeLaunches>,
    ) -> Result<Vec<Step>, GraphError> {
        let device = &ctx.device;
        let mut binder = Binder::new(
            device,
            buffers,
            scratch,
            ctx.max_binding(),
            ctx.limits.max_uniform_buffer_binding_size,
        );
        resolved
            .into_iter()
            .map(|nl| {
                let node = &graph.nodes[nl.node];
                let err = |source: OpError| GraphError::Op {
                    node: node.name.clone(),
                    source,
                };
                let mut dispatches = Vec::with_capacity(nl.launches.len());
                for r in nl.launches {
                    let l = &r.launch;
                    let kernel = ctx
                        .pipelines
                        .get(
                            device,
                            l.shader,
                            l.entry,
                            &l.constants,
                            &r.half,
                            l.params.len(),
                        )
                        .map_err(|e| err(OpError(e.to_string())))?;
                    let bind_group = binder.bind_group(node, descs, &kernel, l).map_err(err)?;
                    dispatches.push(Dispatch {
                        pipeline: kernel.pipeline,
                        bind_group,
                        groups: r.groups,
                        kernel: format!("{}:{}", l.shader, l.entry),
                    });
                }
                Ok(Step {
                    node: nl.node,
                    dispatches,
                    flops: nl.flops,
                })
            })
            .collect()
    }

    /// Fill every activation buffer with this bit pattern before each run, so a kernel
    /// that skips an element shows up in tests.
    pub fn set_poison(&mut self, bits: Option<u32>) {
        self.poison = bits;
    }

    /// Turns per-node timestamps off (one compute pass for the whole run) or back on.
    pub fn set_profiling(&mut self, on: bool) {
        if !on {
            self.timer = None;
        } else if self.timer.is_none() && self.ctx.has_timestamps() {
            self.timer = Some(GpuTimer::new(&self.ctx.device, self.steps.len()));
        }
    }

    /// Profile runs time each launch too (native builds only): one submission and
    /// wait a launch, on the host clock, so a node's time is the sum of its
    /// launches' and includes a submission's overhead each (negligible on a software
    /// adapter, some microseconds on a GPU). The times are in each node's `launches`.
    pub fn set_launch_timing(&mut self, on: bool) {
        self.launch_timing = on && cfg!(not(target_arch = "wasm32"));
    }

    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    pub fn memory_plan(&self) -> &MemoryPlan {
        &self.plan
    }

    /// Bytes of the activation buffers this executor binds (with
    /// [`GpuExecutor::new_sharing`], the group's, at least this plan's).
    pub fn arena_bytes(&self) -> u64 {
        self.arena.bytes()
    }

    /// Bytes of the scratch textures (`Bind::Scratch`), part of
    /// [`GpuExecutor::arena_bytes`].
    pub fn scratch_bytes(&self) -> u64 {
        self.arena.scratch_bytes()
    }

    /// Whether `other` runs in the same activation buffers ([`GpuExecutor::new_sharing`]).
    pub fn shares_buffers_with(&self, other: &GpuExecutor) -> bool {
        Arc::ptr_eq(&self.arena, &other.arena)
    }

    /// Bytes of constants (weights) on the device.
    pub fn const_bytes(&self) -> u64 {
        self.buffers.const_bytes
    }

    /// Number of dispatches one run records.
    pub fn dispatch_count(&self) -> usize {
        self.steps.iter().map(|s| s.dispatches.len()).sum()
    }

    pub fn profile(&self) -> Option<&Profile> {
        self.profile.as_ref()
    }

    /// Runs the graph once; returns its outputs in `graph.outputs` order. Blocks
    /// until the outputs are read back (native targets; the browser awaits
    /// [`GpuExecutor::run_async`]).
    pub fn run(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        crate::gpu::context::pollster_or_ready(self.run_async(inputs))
    }

    /// [`GpuExecutor::run`] as a future that awaits the readback.
    pub async fn run_async(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        let inputs = self.graph.check_inputs(inputs)?;
        let ctx = self.ctx.clone();
        let mut out = None;
        ctx.scoped_async(async {
            out = Some(self.run_scoped(&inputs).await);
            Ok(())
        })
        .await
        .map_err(GraphError::Gpu)?;
        out.expect("run ran")
    }

    async fn run_scoped(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        let queue = &self.ctx.queue;
        if let Some(bits) = self.poison {
            for slot in self.buffers.slots() {
                let words = vec![bits; (slot.size() / 4) as usize];
                queue.write_buffer(slot, 0, bytemuck::cast_slice(&words));
            }
        }
        for (id, t) in inputs {
            let id = *id;
            let d = &self.descs[id.0];
            let bytes = t.to_bytes();
            for p in 0..d.parts.len() {
                queue.write_buffer(self.buffers.buffer(id, p), 0, &part_of(&bytes, d, p));
            }
        }

        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("run") });
        let mut host_seconds = Vec::new();
        let mut launch_seconds: Vec<Vec<LaunchTime>> = Vec::new();
        match &self.timer {
            Some(_) if self.host_timed || self.launch_timing => {
                // A software adapter: one submission a node (with launch timing, one a
                // launch, on any adapter), timed on the host.
                // lavapipe's timestamps come out wrong once a kernel has used a texture
                // (the scratch texture): the passes of other nodes then read as taking
                // no time. On a CPU adapter the host clock around a submission and its
                // wait is the node's time. The uploads above go first.
                let device = &self.ctx.device;
                let wait = || {
                    device
                        .poll(wgpu::PollType::wait_indefinitely())
                        .map_err(|e| GraphError::Gpu(GpuError::Validation(e.to_string())))
                };
                queue.submit([]);
                wait()?;
                let submit = |label: &str, dispatches: &[Dispatch]| {
                    let t = std::time::Instant::now();
                    let mut enc = device.create_command_encoder(&Default::default());
                    {
                        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some(label),
                            timestamp_writes: None,
                        });
                        record(&mut pass, dispatches);
                    }
                    queue.submit([enc.finish()]);
                    wait().map(|_| t.elapsed().as_secs_f64())
                };
                for step in &self.steps {
                    let name = &self.graph.nodes[step.node].name;
                    if !self.launch_timing {
                        host_seconds.push(submit(name, &step.dispatches)?);
                        continue;
                    }
                    let mut launches: Vec<LaunchTime> = Vec::new();
                    for d in &step.dispatches {
                        let one = LaunchTime {
                            kernel: d.kernel.clone(),
                            seconds: submit(name, std::slice::from_ref(d))?,
                            count: 1,
                        };
                        add_launches(&mut launches, &one);
                    }
                    host_seconds.push(launches.iter().map(|l| l.seconds).sum());
                    launch_seconds.push(launches);
                }
            }
            Some(timer) => {
                for (i, step) in self.steps.iter().enumerate() {
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some(&self.graph.nodes[step.node].name),
                        timestamp_writes: Some(timer.writes(i)),
                    });
                    record(&mut pass, &step.dispatches);
                }
                timer.resolve(&mut encoder);
            }
            None => {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("graph"),
                    timestamp_writes: None,
                });
                for step in &self.steps {
                    record(&mut pass, &step.dispatches);
                }
            }
        }
        for (v, bufs) in &self.readback {
            for (p, dst) in bufs.iter().enumerate() {
                encoder.copy_buffer_to_buffer(self.buffers.buffer(*v, p), 0, dst, 0, dst.size());
            }
        }
        queue.submit([encoder.finish()]);

        let mut to_map: Vec<&wgpu::Buffer> = self.readback.iter().flat_map(|(_, b)| b).collect();
        let gpu_timed = !(self.host_timed || self.launch_timing);
        if let Some(timer) = self.timer.as_ref().filter(|_| gpu_timed) {
            to_map.extend(timer.readback());
        }
        let mapped = map_all(&self.ctx.device, &to_map).await?;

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
        if self.timer.is_some() {
            let (seconds, source) = if self.launch_timing {
                (host_seconds, "host clock a launch")
            } else if self.host_timed {
                (host_seconds, "host clock a node (software adapter)")
            } else {
                let period = self.ctx.queue.get_timestamp_period() as f64;
                let s = pass_seconds(&mapped[next..], self.steps.len(), period);
                (s, "gpu timestamps")
            };
            let mut launches = launch_seconds.into_iter();
            let nodes = self
                .steps
                .iter()
                .zip(seconds)
                .map(|(s, seconds)| {
                    let node = &self.graph.nodes[s.node];
                    NodeTime {
                        name: node.name.clone(),
                        kind: node.op.kind(),
                        seconds,
                        flops: s.flops,
                        launches: launches.next().unwrap_or_default(),
                    }
                })
                .collect();
            self.profile = Some(Profile { nodes, source });
        }
        Ok(outputs)
    }
}

/// A future that is ready when `pending` map callbacks have come in (with the first
/// error, if any).
#[derive(Clone)]
struct MapWait(Arc<Mutex<MapState>>);

struct MapState {
    pending: usize,
    error: Option<String>,
    waker: Option<std::task::Waker>,
}

impl MapWait {
    fn new(pending: usize) -> Self {
        Self(Arc::new(Mutex::new(MapState {
            pending,
            error: None,
            waker: None,
        })))
    }

    fn done(&self, result: Result<(), String>) {
        let mut s = self.0.lock().expect("map state");
        s.pending = s.pending.saturating_sub(1);
        if let Err(e) = result {
            s.error.get_or_insert(e);
        }
        if s.pending == 0 {
            if let Some(w) = s.waker.take() {
                w.wake();
            }
        }
    }
}

impl std::future::Future for MapWait {
    type Output = Result<(), String>;

    fn poll(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Self::Output> {
        let mut s = self.0.lock().expect("map state");
        if s.pending == 0 {
            return std::task::Poll::Ready(s.error.take().map_or(Ok(()), Err));
        }
        s.waker = Some(cx.waker().clone());
        std::task::Poll::Pending
    }
}

fn record(pass: &mut wgpu::ComputePass<'_>, dispatches: &[Dispatch]) {
    for d in dispatches {
        pass.set_pipeline(&d.pipeline);
        pass.set_bind_group(0, &d.bind_group, &[]);
        pass.dispatch_workgroups(d.groups.0, d.groups.1, 1);
    }
}

/// Maps buffers for reading, waits, and copies their contents out. Natively the wait
/// is `device.poll`; in the browser the map callbacks come from the page's event loop
/// and wake the future.
async fn map_all(
    device: &wgpu::Device,
    buffers: &[&wgpu::Buffer],
) -> Result<Vec<Vec<u8>>, GpuError> {
    let maps = MapWait::new(buffers.len());
    for b in buffers.iter() {
        let maps = maps.clone();
        b.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            maps.done(r.map_err(|e| e.to_string()));
        });
    }
    #[cfg(not(target_arch = "wasm32"))]
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| GpuError::Readback(e.to_string()))?;
    #[cfg(target_arch = "wasm32")]
    let _ = device;
    maps.await.map_err(GpuError::Readback)?;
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
