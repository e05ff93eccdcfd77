//! `sphere eval`: score predictions against ground truth with the official completion
//! metrics (SPEC §7) and write `scores.json` and `scores.txt`.
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use sphere::data::{Dataset, VoxelGrid};
use sphere::eval::{evaluate_frames, list_frames, Report};

/// Arguments of `sphere eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth root: ROOT/sequences/SS/voxels/NNNNNN.{label,invalid}.
    #[arg(long, value_name = "ROOT")]
    pub gt: PathBuf,
    /// Prediction root: ROOT/sequences/SS/predictions/NNNNNN.label (raw ids).
    /// Defaults to the ground-truth root, as in the official evaluator.
    #[arg(long, value_name = "ROOT")]
    pub pred: Option<PathBuf>,
    /// Sequence directory names, comma-separated (default: the dataset's validation split).
    #[arg(long, value_name = "SS,..", value_delimiter = ',')]
    pub sequences: Vec<String>,
    /// Label map and classes: semantickitti (20 classes) or kitti360 (19).
    #[arg(long, default_value = "semantickitti")]
    pub dataset: Dataset,
    /// Directory for scores.json and scores.txt.
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out: PathBuf,
}

/// Runs `sphere eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let map = args.dataset.label_map();
    let sequences: Vec<String> = if args.sequences.is_empty() {
        map.valid_sequences
            .iter()
            .map(|s| format!("{s:02}"))
            .collect()
    } else {
        args.sequences.clone()
    };
    let pred_root = args.pred.as_ref().unwrap_or(&args.gt);
    let frames = list_frames(&args.gt, pred_root, &sequences)?;

    // Hidden automatically when stderr is not a terminal.
    let bar = ProgressBar::new(frames.len() as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames, {eta} left")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix("evaluating");
    // Eval only reads file sizes from the grid; both datasets use 256 x 256 x 32.
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let cm = evaluate_frames(&frames, map, &grid, |_| bar.inc(1))?;
    bar.finish_and_clear();

    let report = Report::new(map, &sequences, frames.len(), &cm);
    print!("{}", report.to_text());
    report
        .write(&args.out)
        .with_context(|| format!("writing scores to {}", args.out.display()))?;
    eprintln!(
        "wrote {} and {}",
        args.out.join("scores.json").display(),
        args.out.join("scores.txt").display()
    );
    Ok(())
}
