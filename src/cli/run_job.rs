//! Runs a library [`Job`] for `sphere complete` and `sphere demo`: progress bar, Ctrl-C,
//! the summary and per-stage times, the scores with `--eval`, failures as the exit status.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};

use sphere::complete::{Job, JobResult};
use sphere::input::DepthSource;
use sphere::model::stages::STAGES;

use super::common::BackendArgs;

/// Prepares and runs `job` on the backend of `backend`, prints what happened, scores
/// the predictions when `eval` is set, and turns failed frames into an error.
pub fn run_and_report(job: &Job, backend: &BackendArgs, eval: bool) -> anyhow::Result<()> {
    let backend = backend.open()?;
    let prepared = job.prepare(&backend)?;
    if let DepthSource::Stereo(s) = prepared.depth() {
        eprintln!("stereo depth: {}", super::stereo::describe(&s.config));
    }
    if prepared.removed_temp_files > 0 {
        eprintln!(
            "removed {} temporary files left by an interrupted run",
            prepared.removed_temp_files
        );
    }
    eprintln!(
        "config {} on {}, {} frames of {}, depth source {}",
        prepared.config.name,
        prepared.backend_name,
        prepared.frames.len(),
        prepared.sequence_names().join(","),
        sphere::input::depth::describe_label(&prepared.depth().label())
    );

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C (or a failure to install the handler) falls back to the default.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\ninterrupted: finishing the current frame, then stopping");
        });
    }
    let bar = ProgressBar::new(prepared.frames.len() as u64);
    if let Ok(style) = ProgressStyle::with_template(
        "{prefix} [{bar:40}] {pos}/{len} frames, {per_sec}, {eta} left",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix("completing");
    let result = prepared.run(&stop, |_| bar.inc(1));
    bar.finish_and_clear();
    report(&result, eval)
}

/// Prints the summary, scores with `eval`, and turns failures into the exit status.
fn report(job: &JobResult, eval: bool) -> anyhow::Result<()> {
    let summary = &job.summary;
    let done = summary.done.len();
    println!(
        "{done} frames completed, {} skipped (already done), {} failed in {:.1} s ({:.2} frames/s)",
        summary.skipped,
        summary.failed.len(),
        summary.seconds,
        done as f64 / summary.seconds.max(1e-9)
    );
    println!(
        "depth source: {}",
        sphere::input::depth::describe_label(&job.depth_label)
    );
    let device: f64 = summary.stage_seconds.iter().sum();
    if device > 0.0 {
        println!("device time per stage (all frames):");
        for (name, s) in STAGES.iter().zip(&summary.stage_seconds) {
            println!("  {name:<34} {:>9.2} s {:>6.1}%", s, 100.0 * s / device);
        }
    }
    if eval && !summary.interrupted {
        match job.score()? {
            None => println!("--eval: no frames with voxel ground truth and a prediction"),
            Some(report) => {
                print!("{}", report.to_text());
                report.write(&job.out)?;
            }
        }
    }
    if let Some(reason) = &summary.fatal {
        anyhow::bail!("stopped after {done} frames: {reason}");
    }
    if summary.interrupted {
        anyhow::bail!("interrupted after {done} frames; rerun with --resume to finish");
    }
    if !summary.failed.is_empty() {
        eprintln!("failed frames:");
        for (f, e) in &summary.failed {
            eprintln!("  {}/{:06}: {e}", f.sequence, f.frame);
        }
        anyhow::bail!(
            "{} of {} frames failed",
            summary.failed.len(),
            job.frames.len()
        );
    }
    Ok(())
}
