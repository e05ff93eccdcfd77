//! The `sphere` command line.
use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser, Debug)]
#[command(name = "sphere", version, about = "SPHERE 3D semantic scene completion on wgpu")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Score predictions against ground truth with the official metrics.
    Eval(cli::eval::EvalArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Eval(args) => cli::eval::run(args),
    }
}
