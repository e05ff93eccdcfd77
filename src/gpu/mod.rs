//! The device side: adapter selection, shader sources, buffers and pipelines.

pub mod context;
pub mod pipelines;
pub mod shaders;

pub use context::{GpuContext, GpuError, GpuOptions};
