//! Choosing where graphs run: a GPU adapter through wgpu, or the CPU references.

use std::sync::Arc;

use crate::gpu::{GpuContext, GpuError, GpuOptions};
use crate::graph::cpu::CpuExecutor;
use crate::graph::gpu::GpuExecutor;
use crate::graph::{Executor, Graph, GraphError};

/// What the user asked for (`--backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum BackendChoice {
    /// A GPU adapter if there is one (hardware first, then software), else the CPU.
    #[default]
    Auto,
    /// A GPU adapter or an error.
    Gpu,
    /// The plain Rust CPU references.
    Cpu,
}

/// An opened backend.
#[derive(Clone)]
pub enum Backend {
    Gpu(Arc<GpuContext>),
    Cpu,
}

impl Backend {
    /// Opens the backend; `Auto` falls back to the CPU and returns the reason as a
    /// warning to print.
    pub fn open(
        choice: BackendChoice,
        options: &GpuOptions,
    ) -> Result<(Self, Option<String>), GpuError> {
        match choice {
            BackendChoice::Cpu => Ok((Backend::Cpu, None)),
            BackendChoice::Gpu => Ok((Backend::Gpu(Arc::new(GpuContext::new(options)?)), None)),
            BackendChoice::Auto => match GpuContext::new(options) {
                Ok(ctx) => Ok((Backend::Gpu(Arc::new(ctx)), None)),
                Err(e @ GpuError::NoMatchingAdapter { .. }) => Err(e),
                Err(e) => Ok((
                    Backend::Cpu,
                    Some(format!("{e}; falling back to the cpu backend")),
                )),
            },
        }
    }

    /// An executor for `graph` on this backend.
    pub fn executor(&self, graph: Graph) -> Result<Executor, GraphError> {
        Ok(match self {
            Backend::Gpu(ctx) => Executor::Gpu(Box::new(GpuExecutor::new(ctx, graph)?)),
            Backend::Cpu => Executor::Cpu(CpuExecutor::fast(graph)?),
        })
    }

    /// Executors for graphs that run one after another, never interleaved: on a GPU
    /// they share their activation buffers ([`GpuExecutor::new_sharing`]).
    pub fn executors_sharing(&self, graphs: Vec<Graph>) -> Result<Vec<Executor>, GraphError> {
        Ok(match self {
            Backend::Gpu(ctx) => GpuExecutor::new_sharing(ctx, graphs)?
                .into_iter()
                .map(|e| Executor::Gpu(Box::new(e)))
                .collect(),
            Backend::Cpu => graphs
                .into_iter()
                .map(|g| Ok(Executor::Cpu(CpuExecutor::fast(g)?)))
                .collect::<Result<_, GraphError>>()?,
        })
    }

    /// "llvmpipe (Vulkan)" or "cpu".
    pub fn name(&self) -> String {
        match self {
            Backend::Gpu(ctx) => format!("{} ({:?})", ctx.info.name, ctx.info.backend),
            Backend::Cpu => "cpu (Rust references)".to_string(),
        }
    }
}
