//! `sphere eval`: score predictions against ground truth.
use clap::Args;

/// Arguments of `sphere eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {}

pub fn run(_args: &EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("sphere eval is not implemented yet")
}
