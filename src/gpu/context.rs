//! Adapter selection and the device context every kernel runs on.
//!
//! Order of preference: an adapter named by `--adapter` / `SPHERE_ADAPTER` /
//! `WGPU_ADAPTER_NAME` (substring, case-insensitive); otherwise hardware first
//! (discrete, integrated, virtual) and a software adapter (e.g. Mesa's "llvmpipe")
//! when no hardware adapter exists. `WGPU_BACKEND` restricts the backends searched.

use std::fmt::Write as _;
use std::sync::{Arc, Mutex};

use thiserror::Error;

/// Environment variable naming the adapter to use (substring of its name).
pub const ADAPTER_ENV: &str = "SPHERE_ADAPTER";

/// The Debian/Ubuntu package that provides a software Vulkan adapter.
pub const SOFTWARE_VULKAN_PACKAGE: &str = "mesa-vulkan-drivers";

/// Errors of adapter and device selection.
#[derive(Debug, Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (searched backends: {backends}); install a Vulkan driver, \
         e.g. `apt-get install -y {SOFTWARE_VULKAN_PACKAGE}` for the software adapter llvmpipe, \
         or run with `--backend cpu`"
    )]
    NoAdapter { backends: String },
    #[error("no adapter matches {wanted:?}; available adapters: {available}")]
    NoMatchingAdapter { wanted: String, available: String },
    #[error("could not open a device on adapter {adapter:?}: {message}")]
    RequestDevice { adapter: String, message: String },
    #[error("GPU buffer readback failed: {0}")]
    Readback(String),
    #[error("the GPU device was lost ({0}); rerun (with --resume for `sphere complete`)")]
    DeviceLost(String),
    #[error("GPU error: {0}")]
    Device(String),
    #[error("{0}")]
    Validation(String),
}

/// Options for opening a [`GpuContext`].
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Substring of the adapter name to pick; falls back to the environment.
    pub adapter: Option<String>,
    /// Ask for a smaller max storage binding than the adapter offers (bytes).
    /// Tests use it to exercise the chunked binding of large tensors cheaply.
    pub max_storage_binding: Option<u64>,
    /// Refuse graphs whose activations need more bytes than this (default: the
    /// `SPHERE_MAX_DEVICE_BYTES` environment variable, else no cap).
    pub memory_budget: Option<u64>,
    /// Do not use subgroup operations even where the adapter offers them (also
    /// `SPHERE_NO_SUBGROUPS=1`); tests use it to check both kernel variants.
    pub no_subgroups: bool,
}

/// An open device with what we learned about its adapter.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub features: wgpu::Features,
    pub limits: wgpu::Limits,
    /// Largest activation memory a graph may plan (with executors sharing their
    /// buffers, the group together: the engine's two graphs), if capped.
    pub memory_budget: Option<u64>,
    /// Set (with the reason) when the device is lost.
    pub lost: Arc<Mutex<Option<String>>>,
    /// The last error wgpu reported outside an error scope (instead of panicking).
    pub uncaptured: Arc<Mutex<Option<String>>>,
    /// Compiled pipelines, shared by every executor on this device.
    pub pipelines: super::pipelines::PipelineCache,
}

fn device_rank(device_type: wgpu::DeviceType) -> u8 {
    match device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Whether the adapter is a software rasteriser (llvmpipe, SwiftShader, WARP).
pub fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "warp"]
            .iter()
            .any(|s| info.name.to_lowercase().contains(s))
}

fn wanted_adapter(options: &GpuOptions) -> Option<String> {
    options
        .adapter
        .clone()
        .or_else(|| std::env::var(ADAPTER_ENV).ok())
        .or_else(|| std::env::var("WGPU_ADAPTER_NAME").ok())
        .filter(|s| !s.trim().is_empty())
}

/// Polls a future that is ready at once: on native targets every await inside the
/// engine's futures completes synchronously (readback waits in `device.poll`); in
/// the browser, where nothing may block, the scoped work has no awaits that wait.
pub fn pollster_or_ready<T>(f: impl std::future::Future<Output = T>) -> T {
    #[cfg(not(target_arch = "wasm32"))]
    {
        pollster::block_on(f)
    }
    #[cfg(target_arch = "wasm32")]
    {
        let mut f = std::pin::pin!(f);
        let waker = std::task::Waker::noop();
        match f.as_mut().poll(&mut std::task::Context::from_waker(waker)) {
            std::task::Poll::Ready(v) => v,
            std::task::Poll::Pending => {
                panic!("a blocking call in the browser: use the engine's _async methods")
            }
        }
    }
}

/// Lists the adapters this machine offers, best first.
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let (_, adapters) = enumerate();
    adapters.iter().map(|a| a.get_info()).collect()
}

fn enumerate() -> (wgpu::Instance, Vec<wgpu::Adapter>) {
    let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    let backends = desc.backends;
    let instance = wgpu::Instance::new(desc);
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    // Hardware before software; among equals, native APIs before OpenGL.
    adapters.sort_by_key(|a| {
        let info = a.get_info();
        (
            device_rank(info.device_type),
            info.backend == wgpu::Backend::Gl,
        )
    });
    (instance, adapters)
}

/// The optional features the kernels use: timestamps, f16, and subgroups where they
/// have 8 lanes or more (the subgroup kernels broadcast from lanes 0..7).
fn wanted_features(info: &wgpu::AdapterInfo, options: &GpuOptions) -> wgpu::Features {
    let mut wanted = wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::SHADER_F16;
    let no_subgroups =
        options.no_subgroups || std::env::var("SPHERE_NO_SUBGROUPS").is_ok_and(|v| v == "1");
    if !no_subgroups && info.subgroup_min_size >= 8 {
        wanted |= wgpu::Features::SUBGROUP;
    }
    wanted
}

/// The device the engine asks of `adapter`: the adapter's own limits (large storage
/// bindings) and the optional features it offers of [`wanted_features`].
pub fn device_descriptor(
    adapter: &wgpu::Adapter,
    options: &GpuOptions,
) -> wgpu::DeviceDescriptor<'static> {
    let info = adapter.get_info();
    let features = adapter.features() & wanted_features(&info, options);
    let mut limits = adapter.limits();
    if let Some(cap) = options.max_storage_binding {
        limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(cap);
    }
    wgpu::DeviceDescriptor {
        label: Some("sphere"),
        required_features: features,
        required_limits: limits,
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    }
}

impl GpuContext {
    /// Opens the best adapter according to `options` (see the module docs).
    pub fn new(options: &GpuOptions) -> Result<Self, GpuError> {
        let (_instance, adapters) = enumerate();
        if adapters.is_empty() {
            let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
            return Err(GpuError::NoAdapter {
                backends: format!("{:?}", desc.backends),
            });
        }
        let adapter = match wanted_adapter(options) {
            Some(wanted) => {
                let needle = wanted.to_lowercase();
                adapters
                    .into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&needle))
                    .ok_or_else(|| GpuError::NoMatchingAdapter {
                        wanted,
                        available: list_adapters()
                            .iter()
                            .map(|i| format!("{:?} ({:?})", i.name, i.backend))
                            .collect::<Vec<_>>()
                            .join(", "),
                    })?
            }
            None => adapters.into_iter().next().expect("non-empty"),
        };
        Self::open(adapter, options)
    }

    fn open(adapter: wgpu::Adapter, options: &GpuOptions) -> Result<Self, GpuError> {
        let info = adapter.get_info();
        let desc = device_descriptor(&adapter, options);
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            GpuError::RequestDevice {
                adapter: info.name.clone(),
                message: e.to_string(),
            }
        })?;
        Ok(Self::from_device(info, device, queue, options))
    }

    /// A context on a device someone else opened (the browser page's, which eframe
    /// requests with [`device_descriptor`]): the features it has, less the subgroup
    /// kernels where subgroups are under 8 lanes or `options` turns them off.
    pub fn from_device(
        info: wgpu::AdapterInfo,
        device: wgpu::Device,
        queue: wgpu::Queue,
        options: &GpuOptions,
    ) -> Self {
        let features = device.features() & wanted_features(&info, options);
        let limits = device.limits();
        let lost = Arc::new(Mutex::new(None));
        {
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, message| {
                if let Ok(mut l) = lost.lock() {
                    *l = Some(format!("{reason:?}: {message}"));
                }
            });
        }
        let uncaptured = Arc::new(Mutex::new(None));
        {
            let slot = uncaptured.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut s) = slot.lock() {
                    *s = Some(e.to_string());
                }
            }));
        }
        Self {
            lost,
            uncaptured,
            device,
            queue,
            info,
            features,
            limits,
            memory_budget: options.memory_budget.or_else(|| {
                std::env::var("SPHERE_MAX_DEVICE_BYTES")
                    .ok()
                    .and_then(|v| v.trim().parse().ok())
            }),
            pipelines: Default::default(),
        }
    }

    /// Err when the device was lost.
    pub fn check_alive(&self) -> Result<(), GpuError> {
        match self.lost.lock().ok().and_then(|l| l.clone()) {
            Some(reason) => Err(GpuError::DeviceLost(reason)),
            None => Ok(()),
        }
    }

    /// Runs `f` inside validation and out-of-memory error scopes; a captured error (or
    /// a lost device) becomes an Err.
    pub fn scoped<T>(&self, f: impl FnOnce() -> Result<T, GpuError>) -> Result<T, GpuError> {
        pollster_or_ready(self.scoped_async(async { f() }))
    }

    /// [`GpuContext::scoped`] around a future (a run that awaits its readback). In the
    /// browser the scopes would interleave with the page's own rendering between
    /// awaits, so there the error wgpu reports outside any scope is checked instead.
    pub async fn scoped_async<T>(
        &self,
        f: impl std::future::Future<Output = Result<T, GpuError>>,
    ) -> Result<T, GpuError> {
        self.check_alive()?;
        #[cfg(not(target_arch = "wasm32"))]
        {
            let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
            let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
            let result = f.await;
            let v = validation.pop().await;
            let o = oom.pop().await;
            self.check_alive()?;
            if let Some(e) = o.or(v) {
                return Err(GpuError::Device(e.to_string()));
            }
            result
        }
        #[cfg(target_arch = "wasm32")]
        {
            let result = f.await;
            // The first error the device reported says more than its loss does.
            if let Some(e) = self.uncaptured.lock().ok().and_then(|mut u| u.take()) {
                return Err(GpuError::Device(e));
            }
            self.check_alive()?;
            result
        }
    }

    /// Largest byte size one storage binding may have on this device.
    pub fn max_binding(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size
    }

    /// What the kernels may rely on beyond baseline WebGPU.
    pub fn caps(&self) -> crate::ops::launch::DeviceCaps {
        use crate::ops::launch::DeviceCaps;
        if self.features.contains(wgpu::Features::SUBGROUP) {
            DeviceCaps::with_subgroups(self.info.subgroup_max_size)
        } else {
            DeviceCaps::default()
        }
    }

    /// Whether per-node GPU times can be measured.
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// A multi-line report of the adapter, its features and limits (`sphere info`).
    pub fn report(&self) -> String {
        let i = &self.info;
        let l = &self.limits;
        let mut s = String::new();
        let _ = writeln!(s, "adapter      {}", i.name);
        let _ = writeln!(s, "backend      {:?}", i.backend);
        let _ = writeln!(
            s,
            "device type  {:?}{}",
            i.device_type,
            if is_software(i) { " (software)" } else { "" }
        );
        let _ = writeln!(s, "driver       {} {}", i.driver, i.driver_info);
        let _ = writeln!(s, "vendor/id    {:#06x}/{:#06x}", i.vendor, i.device);
        let _ = writeln!(s, "features     {:?}", self.features);
        let _ = writeln!(s, "limits");
        let rows: [(&str, u64); 9] = [
            ("max_buffer_size", l.max_buffer_size),
            (
                "max_storage_buffer_binding_size",
                l.max_storage_buffer_binding_size,
            ),
            (
                "max_storage_buffers_per_shader_stage",
                l.max_storage_buffers_per_shader_stage as u64,
            ),
            (
                "max_compute_workgroup_storage_size",
                l.max_compute_workgroup_storage_size as u64,
            ),
            (
                "max_compute_invocations_per_workgroup",
                l.max_compute_invocations_per_workgroup as u64,
            ),
            (
                "max_compute_workgroups_per_dimension",
                l.max_compute_workgroups_per_dimension as u64,
            ),
            (
                "min_storage_buffer_offset_alignment",
                l.min_storage_buffer_offset_alignment as u64,
            ),
            ("max_bind_groups", l.max_bind_groups as u64),
            (
                "max_uniform_buffer_binding_size",
                l.max_uniform_buffer_binding_size,
            ),
        ];
        for (name, value) in rows {
            let _ = writeln!(s, "  {name:<40} {value}");
        }
        s
    }
}
