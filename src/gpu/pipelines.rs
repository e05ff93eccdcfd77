//! Compute pipelines, compiled once per (shader, entry point, override constants) and
//! cached on the context.
//!
//! Every shader file gets one explicit bind group layout, derived from its resource
//! declarations with naga: all entry points of a file share it, so an entry point that
//! leaves a binding unused still takes the same bind group (auto-derived layouts would
//! drop that binding). A file's f16-storage variants (`#dtype` bindings bound to f16
//! tensors) are modules of their own.
//!
//! Every kernel's uniform parameters are a `#[repr(C)]` Pod struct on the Rust side
//! (`ops::Launch::params`); getting a pipeline checks its size against the `Params`
//! struct naga reflects for the shader's binding 0, so a field added on one side only
//! is an error naming the kernel, not garbage read by the GPU.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use thiserror::Error;

use super::shaders::{self, ShaderError};

/// The runtime checks naga compiles into our kernels: all of wgpu's but the loop bound.
///
/// That bound gives every loop an iteration counter (two u32s, decremented and tested
/// each iteration) so that no loop can run forever. On llvmpipe it is a second exit of
/// every loop, which also keeps Mesa from unrolling short counted loops and from
/// promoting the arrays they index to registers: without it `small`'s head took 1.46-1.86
/// s instead of 1.91-2.25 s (1 thread, three alternated pairs, 2026-12-24; README
/// "Measured"), while the convolutions barely moved.
///
/// Every loop in shaders/ ends without it: each is a `for` over a `u32` counter that
/// starts at a value, steps up by a constant (`++` or `+= 4u`) and stops at a bound, or
/// a reviewed `while` whose counter only falls (tests/shaders.rs
/// `every_shader_loop_ends` checks both on every shader file). Bounds checks, integer
/// division checks and the rest stay on.
pub fn runtime_checks() -> wgpu::ShaderRuntimeChecks {
    wgpu::ShaderRuntimeChecks {
        force_loop_bounding: false,
        ..wgpu::ShaderRuntimeChecks::checked()
    }
}

/// A kernel that cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PipelineError {
    #[error(transparent)]
    Shader(#[from] ShaderError),
    #[error("shaders/{shader}: binding group {group} is not supported (use group 0)")]
    BindGroup { shader: String, group: u32 },
    #[error("shaders/{shader}: resource in address space {space} is not supported")]
    AddressSpace { shader: String, space: String },
    #[error("{shader}:{entry}: the shader has no uniform Params at binding 0")]
    NoParams { shader: String, entry: String },
    #[error(
        "{shader}:{entry}: the kernel's parameters are {rust} bytes but its WGSL Params \
         struct is {wgsl} bytes"
    )]
    ParamsSize {
        shader: String,
        entry: String,
        rust: usize,
        wgsl: u64,
    },
    #[error(
        "{shader}:{entry}: the kernel's parameters fill {padded} bytes (whole 16-byte \
         rows) but its binding-0 uniform declares {binding} bytes"
    )]
    ParamsBinding {
        shader: String,
        entry: String,
        padded: u64,
        binding: u64,
    },
}

/// The size of a kernel's parameters as its shader declares them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ParamsLayout {
    /// Bytes of the `Params` struct: the type of the binding-0 uniform, or, for the
    /// kernels that read their parameters as an array of words (see common.wgsl), the
    /// struct named `Params` they unpack them into.
    pub struct_bytes: u64,
    /// Bytes the binding-0 uniform declares.
    pub binding_bytes: u64,
}

/// The [`ParamsLayout`] of a validated module, `None` without a binding-0 uniform.
pub fn params_layout(module: &naga::Module) -> Option<ParamsLayout> {
    let ctx = module.to_ctx();
    let (_, var) = module.global_variables.iter().find(|(_, v)| {
        v.space == naga::AddressSpace::Uniform
            && v.binding
                .as_ref()
                .is_some_and(|b| b.group == 0 && b.binding == 0)
    })?;
    let ty = &module.types[var.ty];
    let binding_bytes = ty.inner.size(ctx) as u64;
    let struct_bytes = match ty.inner {
        naga::TypeInner::Struct { span, .. } => span as u64,
        _ => module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Params"))
            .map_or(binding_bytes, |(_, t)| t.inner.size(ctx) as u64),
    };
    Some(ParamsLayout {
        struct_bytes,
        binding_bytes,
    })
}

/// Checks parameters of `bytes` bytes (the Rust struct, unpadded) for `entry` of
/// `shader` against the shader's `layout`: they must be the size of its `Params`
/// struct, and the uniform buffer the executor uploads — the bytes padded to whole
/// 16-byte rows, the granularity of uniform bindings — must cover the binding.
pub fn check_params(
    shader: &str,
    entry: &str,
    layout: Option<ParamsLayout>,
    bytes: usize,
) -> Result<(), PipelineError> {
    let Some(layout) = layout else {
        return Err(PipelineError::NoParams {
            shader: shader.to_string(),
            entry: entry.to_string(),
        });
    };
    if bytes as u64 != layout.struct_bytes {
        return Err(PipelineError::ParamsSize {
            shader: shader.to_string(),
            entry: entry.to_string(),
            rust: bytes,
            wgsl: layout.struct_bytes,
        });
    }
    let padded = (bytes as u64).div_ceil(16).max(1) * 16;
    if padded < layout.binding_bytes {
        return Err(PipelineError::ParamsBinding {
            shader: shader.to_string(),
            entry: entry.to_string(),
            padded,
            binding: layout.binding_bytes,
        });
    }
    Ok(())
}

/// [`check_params`] against the shader file itself (its f32 variant; the f16 ones
/// declare the same parameters), without a device.
pub fn check_kernel_params(shader: &str, entry: &str, bytes: usize) -> Result<(), PipelineError> {
    let module = shaders::validate(shader)?;
    check_params(shader, entry, params_layout(&module), bytes)
}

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
    /// The shader's declared parameters.
    pub params: Option<ParamsLayout>,
}

struct Module {
    module: wgpu::ShaderModule,
    bind_layout: Arc<wgpu::BindGroupLayout>,
    pipeline_layout: wgpu::PipelineLayout,
    uniform_bindings: Arc<Vec<u32>>,
    params: Option<ParamsLayout>,
}

/// A cache of shader modules and compute pipelines.
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<ModuleKey, Arc<Module>>>,
    pipelines: Mutex<HashMap<Key, Kernel>>,
}

/// Bind group layout entries of a module's group-0 resources.
fn layout_entries(
    shader: &str,
    module: &naga::Module,
) -> Result<Vec<wgpu::BindGroupLayoutEntry>, PipelineError> {
    let mut entries = Vec::new();
    for (_, var) in module.global_variables.iter() {
        let Some(binding) = &var.binding else {
            continue;
        };
        if binding.group != 0 {
            return Err(PipelineError::BindGroup {
                shader: shader.to_string(),
                group: binding.group,
            });
        }
        let buffer = |ty| wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        };
        let ty = match var.space {
            naga::AddressSpace::Uniform => buffer(wgpu::BufferBindingType::Uniform),
            naga::AddressSpace::Storage { access } => buffer(wgpu::BufferBindingType::Storage {
                read_only: !access.contains(naga::StorageAccess::STORE),
            }),
            naga::AddressSpace::Handle => scratch_texture(shader, &module.types[var.ty].inner)?,
            other => {
                return Err(PipelineError::AddressSpace {
                    shader: shader.to_string(),
                    space: format!("{other:?}"),
                })
            }
        };
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: binding.binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty,
            count: None,
        });
    }
    entries.sort_by_key(|e| e.binding);
    Ok(entries)
}

/// The binding type of a texture a kernel declares: only the scratch texture's two
/// views (`ops::launch::Bind::Scratch`), a `texture_2d<f32>` read by textureLoad and a
/// `texture_storage_2d<rgba32float, write>`.
fn scratch_texture(shader: &str, ty: &naga::TypeInner) -> Result<wgpu::BindingType, PipelineError> {
    use naga::{ImageClass, ImageDimension, ScalarKind, StorageFormat};
    let view_dimension = wgpu::TextureViewDimension::D2;
    if let naga::TypeInner::Image {
        dim: ImageDimension::D2,
        arrayed: false,
        class,
    } = ty
    {
        match class {
            ImageClass::Sampled {
                kind: ScalarKind::Float,
                multi: false,
            } => {
                return Ok(wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Float { filterable: false },
                    view_dimension,
                    multisampled: false,
                })
            }
            ImageClass::Storage {
                format: StorageFormat::Rgba32Float,
                access,
            } if !access.contains(naga::StorageAccess::LOAD) => {
                return Ok(wgpu::BindingType::StorageTexture {
                    access: wgpu::StorageTextureAccess::WriteOnly,
                    format: wgpu::TextureFormat::Rgba32Float,
                    view_dimension,
                })
            }
            _ => {}
        }
    }
    Err(PipelineError::AddressSpace {
        shader: shader.to_string(),
        space: format!(
            "handle {ty:?} (textures: texture_2d<f32> or texture_storage_2d<rgba32float, write>)"
        ),
    })
}

impl PipelineCache {
    /// The kernel for `entry` of `shader` with `constants`, its `#dtype` bindings in
    /// `half` (sorted) f16, compiling it on first use; `params` is the byte size of the
    /// parameters it will be given ([`check_params`]).
    pub fn get(
        &self,
        device: &wgpu::Device,
        shader: &str,
        entry: &str,
        constants: &[(&str, f64)],
        half: &[u32],
        params: usize,
    ) -> Result<Kernel, PipelineError> {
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
            check_params(shader, entry, k.params, params)?;
            return Ok(k.clone());
        }
        let module = self.module(device, shader, half)?;
        check_params(shader, entry, module.params, params)?;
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
            params: module.params,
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
    ) -> Result<Arc<Module>, PipelineError> {
        let key: ModuleKey = (shader.to_string(), half.to_vec());
        if let Some(m) = self.modules.lock().expect("cache lock").get(&key) {
            return Ok(m.clone());
        }
        let code = shaders::expand_variant(shader, half)?.code;
        let parsed = shaders::validate_variant(shader, half)?;
        let entries = layout_entries(shader, &parsed)?;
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
            params: params_layout(&parsed),
            // SAFETY: `runtime_checks` keeps every check but naga's loop bound, and
            // every loop in shaders/ ends (see there).
            module: unsafe {
                device.create_shader_module_trusted(
                    wgpu::ShaderModuleDescriptor {
                        label: Some(shader),
                        source: wgpu::ShaderSource::Wgsl(code.into()),
                    },
                    runtime_checks(),
                )
            },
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
