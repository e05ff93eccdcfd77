//! `sphere eval`: score predictions against ground truth with the official completion
//! metrics (SPEC §7) and write `scores.json` and `scores.txt`.
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use sphere::data::Dataset;
use sphere::eval::{score, ScoreSequences};
use sphere::input::Split;

/// Arguments of `sphere eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth root: ROOT/sequences/SS/voxels/NNNNNN.{label,invalid}, or an
    /// SSCBench-KITTI-360 tree (ROOT/data_2d_raw/SEQ/voxels/).
    #[arg(long, value_name = "ROOT")]
    pub gt: PathBuf,
    /// Prediction root: ROOT/sequences/SEQ/predictions/NNNNNN.label (raw ids).
    /// Defaults to the ground-truth root, as in the official evaluator.
    #[arg(long, value_name = "ROOT")]
    pub pred: Option<PathBuf>,
    /// Sequences, comma-separated, full or short names (default: the validation split).
    #[arg(
        long,
        value_name = "SS,..",
        value_delimiter = ',',
        conflicts_with = "split"
    )]
    pub sequences: Vec<String>,
    /// An official split: train, val or test.
    #[arg(long, value_enum)]
    pub split: Option<Split>,
    /// Label map and classes: semantickitti (20 classes) or kitti360 (19); default:
    /// the ground-truth root's layout's.
    #[arg(long)]
    pub dataset: Option<Dataset>,
    /// Directory for scores.json and scores.txt.
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out: PathBuf,
}

/// Runs `sphere eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let sequences = if args.sequences.is_empty() {
        ScoreSequences::Split(args.split.unwrap_or(Split::Val))
    } else {
        ScoreSequences::Names(args.sequences.clone())
    };
    // Hidden automatically when stderr is not a terminal.
    let bar = ProgressBar::new(0);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames, {eta} left")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix("evaluating");
    let report = score(
        &args.gt,
        args.pred.as_deref(),
        &sequences,
        args.dataset,
        |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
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
