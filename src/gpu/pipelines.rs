//! Compute pipelines, compiled once per (shader, entry point, override constants) and
//! cached on the context.
//!
//! Every shader file gets one explicit bind group layout, derived from its resource
//! declarations with naga: all entry points of a file share it, so an entry point that
//! leaves a binding unused still takes the same bind group (auto-derived layouts would
//! drop that binding). A file's f16-storage variants (`#dtype` bindings bound to f16
//! tensors) are modules of their own.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::shaders;

type Key = (String, String, Vec<(String, u64)>, Vec<u32>);

/// A module: a shader file and the bindings its variant stores as f16.
type ModuleKey = (String, Vec<u32>);

/// A compiled entry point and the layout its bind group must follow.
#[derive(Clone)]
pub struct Kernel {
    pub pipeline: Arc<wgpu::ComputePipeline>,
    pub layout: Arc<wgpu::BindGroupLayout>,
    /// The binding numbers that are uniform buffers (their size limit differs).
    pub uniform_bindings: Arc<Vec<u32>>,
}

struct Module {
    module: wgpu::ShaderModule,
    bind_layout: Arc<wgpu::BindGroupLayout>,
    pipeline_layout: wgpu::PipelineLayout,
    uniform_bindings: Arc<Vec<u32>>,
}

/// A cache of shader modules and compute pipelines.
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<ModuleKey, Arc<Module>>>,
    pipelines: Mutex<HashMap<Key, Kernel>>,
}

/// Bind group layout entries of a module's group-0 resources.
fn layout_entries(module: &naga::Module) -> Result<Vec<wgpu::BindGroupLayoutEntry>, String> {
    let mut entries = Vec::new();
    for (_, var) in module.global_variables.iter() {
        let Some(binding) = &var.binding else {
            continue;
        };
        if binding.group != 0 {
            return Err(format!(
                "binding group {} is not supported (use group 0)",
                binding.group
            ));
        }
        let ty = match var.space {
            naga::AddressSpace::Uniform => wgpu::BufferBindingType::Uniform,
            naga::AddressSpace::Storage { access } => wgpu::BufferBindingType::Storage {
                read_only: !access.contains(naga::StorageAccess::STORE),
            },
            other => {
                return Err(format!(
                    "resource in address space {other:?} is not supported"
                ))
            }
        };
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: binding.binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        });
    }
    entries.sort_by_key(|e| e.binding);
    Ok(entries)
}

impl PipelineCache {
    /// The kernel for `entry` of `shader` with `constants`, its `#dtype` bindings in
    /// `half` (sorted) f16, compiling it on first use.
    pub fn get(
        &self,
        device: &wgpu::Device,
        shader: &str,
        entry: &str,
        constants: &[(&str, f64)],
        half: &[u32],
    ) -> Result<Kernel, String> {
        let key: Key = (
            shader.to_string(),
            entry.to_string(),
            constants
                .iter()
                .map(|(n, v)| (n.to_string(), v.to_bits()))
                .collect(),
            half.to_vec(),
        );
        if let Some(k) = self.pipelines.lock().expect("cache lock").get(&key) {
            return Ok(k.clone());
        }
        let module = self.module(device, shader, half)?;
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&format!("{shader}:{entry}")),
            layout: Some(&module.pipeline_layout),
            module: &module.module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        let kernel = Kernel {
            pipeline: Arc::new(pipeline),
            layout: module.bind_layout.clone(),
            uniform_bindings: module.uniform_bindings.clone(),
        };
        self.pipelines
            .lock()
            .expect("cache lock")
            .insert(key, kernel.clone());
        Ok(kernel)
    }

    fn module(
        &self,
        device: &wgpu::Device,
        shader: &str,
        half: &[u32],
    ) -> Result<Arc<Module>, String> {
        let key: ModuleKey = (shader.to_string(), half.to_vec());
        if let Some(m) = self.modules.lock().expect("cache lock").get(&key) {
            return Ok(m.clone());
        }
        let code = shaders::expand_variant(shader, half)?.code;
        let parsed = shaders::validate_variant(shader, half)?;
        let entries = layout_entries(&parsed).map_err(|e| format!("shaders/{shader}: {e}"))?;
        let bind_layout = Arc::new(device.create_bind_group_layout(
            &wgpu::BindGroupLayoutDescriptor {
                label: Some(shader),
                entries: &entries,
            },
        ));
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(shader),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let uniform_bindings = entries
            .iter()
            .filter(|e| {
                matches!(
                    e.ty,
                    wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        ..
                    }
                )
            })
            .map(|e| e.binding)
            .collect();
        let module = Arc::new(Module {
            uniform_bindings: Arc::new(uniform_bindings),
            module: device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(shader),
                source: wgpu::ShaderSource::Wgsl(code.into()),
            }),
            bind_layout,
            pipeline_layout,
        });
        self.modules
            .lock()
            .expect("cache lock")
            .insert(key, module.clone());
        Ok(module)
    }

    /// Number of compiled pipelines (for reports and tests).
    pub fn len(&self) -> usize {
        self.pipelines.lock().expect("cache lock").len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
