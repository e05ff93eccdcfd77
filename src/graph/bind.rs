//! The GPU executor's buffers and bind groups: the slots of the storage plan, the
//! graph's constants, the ops' constant data (uploaded once, shared between launches
//! by pointer), and one bind group per launch, its bindings checked against the
//! device's size limits.

use std::collections::HashMap;
use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::planner::MemoryPlan;
use super::storage::{part_bytes, part_of};
use super::{Graph, Node, ValueId, ValueKind};
use crate::gpu::pipelines::Kernel;
use crate::ops::launch::{
    scratch_texture_texels, uniform_bytes, Bind, Launch, TensorDesc, SCRATCH_TEXTURES,
    SCRATCH_WIDTH,
};
use crate::ops::{op_err, OpError};

/// Where the data of one part of a value lives.
#[derive(Clone, Copy)]
enum Loc {
    Slot(usize),
    Const(usize),
}

/// Every buffer a run binds, and where each value part lives.
pub struct Buffers {
    slots: Vec<wgpu::Buffer>,
    consts: Vec<wgpu::Buffer>,
    /// Bytes of constants (weights) on the device.
    pub const_bytes: u64,
    locs: HashMap<(ValueId, usize), Loc>,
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

/// Activation buffers, one per slot of a memory plan, or shared by the plans of
/// several executors whose runs never overlap ([`super::planner::share`]), and the
/// scratch textures of their launches ([`Bind::Scratch`], indexed by
/// [`crate::ops::launch::ScratchTex`]).
pub struct SlotArena {
    pub buffers: Vec<wgpu::Buffer>,
    pub scratch: Scratches,
}

/// The scratch textures of an arena, each where a launch binds it.
pub type Scratches = [Option<ScratchTexture>; SCRATCH_TEXTURES];

/// The scratch texture: rgba32float, [`SCRATCH_WIDTH`] texels a row.
pub struct ScratchTexture {
    pub view: wgpu::TextureView,
    /// Texels it holds.
    pub texels: u64,
}

impl ScratchTexture {
    /// A texture of at least `texels` texels, or why the device cannot hold one.
    pub fn new(device: &wgpu::Device, texels: u64) -> Result<Self, OpError> {
        let rows = scratch_texture_texels(texels) / SCRATCH_WIDTH;
        let max = device.limits().max_texture_dimension_2d as u64;
        if rows > max || SCRATCH_WIDTH > max {
            return op_err(format!(
                "a launch needs a scratch texture of {texels} texels ({rows} rows of \
                 {SCRATCH_WIDTH}), more than the device's 2D texture limit of {max} \
                 (smaller Winograd blocks need less: {}=MIB)",
                crate::ops::conv::winograd_gpu::BLOCK_ENV
            ));
        }
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("scratch"),
            size: wgpu::Extent3d {
                width: SCRATCH_WIDTH as u32,
                height: rows as u32,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::STORAGE_BINDING,
            view_formats: &[],
        });
        Ok(Self {
            view: texture.create_view(&Default::default()),
            texels: rows * SCRATCH_WIDTH,
        })
    }

    pub fn bytes(&self) -> u64 {
        self.texels * 16
    }
}

impl SlotArena {
    pub fn new(device: &wgpu::Device, slot_bytes: &[u64], scratch: Scratches) -> Self {
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC;
        let buffers = slot_bytes
            .iter()
            .enumerate()
            .map(|(i, &size)| {
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(&format!("activations{i}")),
                    size,
                    usage,
                    mapped_at_creation: false,
                })
            })
            .collect();
        Self { buffers, scratch }
    }

    /// The buffers' and the scratch textures' bytes in all.
    pub fn bytes(&self) -> u64 {
        self.buffers.iter().map(|b| b.size()).sum::<u64>() + self.scratch_bytes()
    }

    /// The scratch textures' bytes.
    pub fn scratch_bytes(&self) -> u64 {
        self.scratch
            .iter()
            .flatten()
            .map(ScratchTexture::bytes)
            .sum()
    }
}

impl Buffers {
    /// Takes the plan's slot buffers (`slots[s]` for slot `s`, at least its size) and
    /// uploads the graph's constant values.
    pub fn new(
        device: &wgpu::Device,
        graph: &Graph,
        descs: &[TensorDesc],
        plan: &MemoryPlan,
        slots: Vec<wgpu::Buffer>,
    ) -> Self {
        debug_assert!(slots
            .iter()
            .zip(&plan.slot_bytes)
            .all(|(b, &n)| b.size() >= n));
        let mut b = Self {
            slots,
            consts: Vec::new(),
            const_bytes: 0,
            locs: HashMap::new(),
        };
        for (r, req) in plan.requests.iter().enumerate() {
            b.locs
                .insert((req.value, req.part), Loc::Slot(plan.slot_of[r]));
        }
        // Constant values of the graph, uploaded part by part.
        for (i, v) in graph.values.iter().enumerate() {
            if let ValueKind::Const(t) = &v.kind {
                let bytes = t.to_bytes();
                let d = &descs[i];
                for p in 0..d.parts.len() {
                    let idx = b.push_const(device, &v.name, &part_of(&bytes, d, p));
                    b.locs.insert((ValueId(i), p), Loc::Const(idx));
                }
            }
        }
        b
    }

    fn push_const(&mut self, device: &wgpu::Device, label: &str, bytes: &[u8]) -> usize {
        self.const_bytes += bytes.len() as u64;
        self.consts.push(upload(device, label, bytes));
        self.consts.len() - 1
    }

    /// The buffer of part `part` of value `v`.
    pub fn buffer(&self, v: ValueId, part: usize) -> &wgpu::Buffer {
        match self.locs[&(v, part)] {
            Loc::Slot(s) => &self.slots[s],
            Loc::Const(c) => &self.consts[c],
        }
    }

    /// The activation buffers (for poisoning).
    pub fn slots(&self) -> &[wgpu::Buffer] {
        &self.slots
    }
}

/// Builds the bind groups of an executor's launches. Ops share constant data between
/// their launches by cloning one `Arc`; the binder uploads each once, keyed by
/// pointer, and keeps every `Arc` alive while it lives so that no address is reused.
pub struct Binder<'a> {
    device: &'a wgpu::Device,
    buffers: &'a mut Buffers,
    scratch: &'a Scratches,
    shared: HashMap<*const Vec<u8>, usize>,
    keep_alive: Vec<Arc<Vec<u8>>>,
    /// Largest storage and uniform binding, in bytes.
    max_storage: u64,
    max_uniform: u64,
}

impl<'a> Binder<'a> {
    pub fn new(
        device: &'a wgpu::Device,
        buffers: &'a mut Buffers,
        scratch: &'a Scratches,
        max_storage: u64,
        max_uniform: u64,
    ) -> Self {
        Self {
            device,
            buffers,
            scratch,
            shared: HashMap::new(),
            keep_alive: Vec::new(),
            max_storage,
            max_uniform,
        }
    }

    /// The bind group of launch `l` of `node` for `kernel`: its uniform parameters at
    /// binding 0, then its binds in order.
    pub fn bind_group(
        &mut self,
        node: &Node,
        descs: &[TensorDesc],
        kernel: &Kernel,
        l: &Launch,
    ) -> Result<wgpu::BindGroup, OpError> {
        // Each bind's buffer and bytes; `Err(t)`: scratch texture `t`.
        let mut resources: Vec<Result<(Loc, u64), usize>> = Vec::new();
        for (bi, b) in l.binds.iter().enumerate() {
            let (loc, size) = match b {
                Bind::Scratch { tex, texels, .. } => {
                    let t = *tex as usize;
                    let have = self.scratch[t].as_ref().map_or(0, |s| s.texels);
                    if *texels > have || self.scratch[t].is_none() {
                        return op_err(format!(
                            "{}: needs {texels} texels of scratch texture {t}, the \
                             executor has {have}",
                            l.shader
                        ));
                    }
                    resources.push(Err(t));
                    continue;
                }
                Bind::Input { input, part } => {
                    let v = node.inputs[*input];
                    (
                        self.buffers.locs[&(v, *part)],
                        part_bytes(&descs[v.0], *part),
                    )
                }
                Bind::Output { output, part } => {
                    let v = node.outputs[*output];
                    (
                        self.buffers.locs[&(v, *part)],
                        part_bytes(&descs[v.0], *part),
                    )
                }
                Bind::Const(data) => {
                    self.keep_alive.push(data.clone());
                    let idx = match self.shared.get(&Arc::as_ptr(data)) {
                        Some(&idx) => idx,
                        None => {
                            let mut bytes = (**data).clone();
                            bytes.resize(bytes.len().div_ceil(16).max(1) * 16, 0);
                            let idx = self.buffers.push_const(self.device, &node.name, &bytes);
                            self.shared.insert(Arc::as_ptr(data), idx);
                            idx
                        }
                    };
                    (Loc::Const(idx), self.buffers.consts[idx].size())
                }
            };
            let limit = if kernel.uniform_bindings.contains(&(bi as u32 + 1)) {
                self.max_uniform
            } else {
                self.max_storage
            };
            if size > limit {
                return op_err(format!(
                    "a binding of {size} bytes exceeds the device limit of {limit}"
                ));
            }
            resources.push(Ok((loc, size)));
        }
        let uniform = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: &uniform_bytes(&l.params),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: uniform.as_entire_binding(),
        }];
        for (i, res) in resources.iter().enumerate() {
            let resource = match *res {
                Err(t) => {
                    let tex = self.scratch[t].as_ref().expect("checked above");
                    wgpu::BindingResource::TextureView(&tex.view)
                }
                Ok((loc, size)) => {
                    let buffer = match loc {
                        Loc::Slot(s) => &self.buffers.slots[s],
                        Loc::Const(c) => &self.buffers.consts[c],
                    };
                    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer,
                        offset: 0,
                        size: std::num::NonZeroU64::new(size),
                    })
                }
            };
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource,
            });
        }
        Ok(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&node.name),
            layout: &kernel.layout,
            entries: &entries,
        }))
    }
}
