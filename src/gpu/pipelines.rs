//! Compute pipelines, compiled once per (shader, entry point, override constants) and
//! cached on the context.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::shaders;

type Key = (String, String, Vec<(String, u64)>);

/// A cache of shader modules and compute pipelines.
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<String, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
}

impl PipelineCache {
    /// The pipeline for `entry` of `shader` with `constants`, compiling it on first use.
    pub fn get(
        &self,
        device: &wgpu::Device,
        shader: &str,
        entry: &str,
        constants: &[(&str, f64)],
    ) -> Result<Arc<wgpu::ComputePipeline>, String> {
        let key: Key = (
            shader.to_string(),
            entry.to_string(),
            constants
                .iter()
                .map(|(n, v)| (n.to_string(), v.to_bits()))
                .collect(),
        );
        if let Some(p) = self.pipelines.lock().expect("cache lock").get(&key) {
            return Ok(p.clone());
        }
        let module = self.module(device, shader)?;
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&format!("{shader}:{entry}")),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        let pipeline = Arc::new(pipeline);
        self.pipelines
            .lock()
            .expect("cache lock")
            .insert(key, pipeline.clone());
        Ok(pipeline)
    }

    fn module(
        &self,
        device: &wgpu::Device,
        shader: &str,
    ) -> Result<Arc<wgpu::ShaderModule>, String> {
        if let Some(m) = self.modules.lock().expect("cache lock").get(shader) {
            return Ok(m.clone());
        }
        let code = shaders::expand(shader)?.code;
        let module = Arc::new(device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(shader),
            source: wgpu::ShaderSource::Wgsl(code.into()),
        }));
        self.modules
            .lock()
            .expect("cache lock")
            .insert(shader.to_string(), module.clone());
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
