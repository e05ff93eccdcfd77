//! Options shared by every subcommand that runs graphs.
use clap::Args;
use sphere::backend::{Backend, BackendChoice};
use sphere::GpuOptions;

#[derive(Args, Debug, Clone)]
pub struct BackendArgs {
    /// Where to run: a GPU adapter (hardware first, else software), or the CPU.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Use the adapter whose name contains this text (also SPHERE_ADAPTER).
    #[arg(long)]
    pub adapter: Option<String>,
}

impl BackendArgs {
    /// Opens the backend, printing the fallback warning if there is one.
    pub fn open(&self) -> anyhow::Result<Backend> {
        let options = GpuOptions {
            adapter: self.adapter.clone(),
            ..Default::default()
        };
        let (backend, warning) = Backend::open(self.backend, &options)?;
        if let Some(w) = warning {
            eprintln!("warning: {w}");
        }
        Ok(backend)
    }
}
