//! `sphere complete`: scene completion over whole sequences, written in the official
//! submission layout.
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use sphere::complete::job::{list_frames, parse_shard, remove_stale_temp_files, shard};
use sphere::complete::load::{DepthSource, FrameLoader};
use sphere::complete::{run, Exports, RunOptions};
use sphere::data::layout::{frame_name, Sequence};
use sphere::data::{Dataset, VoxelGrid};
use sphere::eval::{evaluate_frames, FrameFiles, Report};
use sphere::model::stages::STAGES;
use sphere::model::{Config, Engine, EngineOptions, Weights};

use super::common::BackendArgs;
use super::stereo::SgmArgs;
use sphere::stereo::SgmConfig;

#[derive(Args, Debug)]
pub struct CompleteArgs {
    /// Dataset root: ROOT/sequences/SS/{image_2, calib.txt, poses.txt, ...}. Without
    /// it, the embedded model runs on the embedded demo sequence (`sphere demo`).
    #[arg(long, value_name = "ROOT")]
    pub data: Option<PathBuf>,
    /// Sequences to complete, comma-separated.
    #[arg(long, value_name = "SS,..", value_delimiter = ',')]
    pub sequences: Vec<String>,
    /// Output root: OUT/sequences/SS/predictions/NNNNNN.label.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Config: a shipped name (full, small, tiny) or a JSON file (default: the weights').
    #[arg(long)]
    pub config: Option<String>,
    /// Weights (safetensors, SPEC §5 names; default: the embedded model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Temporal frame offsets, comma-separated (default: the config's), e.g. 0,-3,-6.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub frames: Option<Vec<i64>>,
    /// Depth source: `auto` (velodyne/NNNNNN.bin or depth/NNNNNN.png in the dataset),
    /// `none`, or a root with the same layout.
    #[arg(long, default_value = "auto")]
    pub depth: String,
    /// Depth from the stereo pair instead: semi-global matching of image_2 and image_3
    /// on the device (the SGM options below), back-projected into the LiDAR frame.
    #[arg(long, conflicts_with = "depth")]
    pub stereo: bool,
    #[command(flatten)]
    pub sgm: SgmArgs,
    /// Also write npy and/or ply per frame (OUT/sequences/SS/{npy,ply}/).
    #[arg(long, value_delimiter = ',')]
    pub export: Vec<String>,
    /// Score the predictions against voxels/*.label at the end.
    #[arg(long)]
    pub eval: bool,
    /// Run only shard i of n (frames k with k mod n = i), e.g. 0/4.
    #[arg(long)]
    pub shard: Option<String>,
    /// Skip frames whose prediction exists.
    #[arg(long)]
    pub resume: bool,
    /// Predict every image, not only the frames with voxel ground truth.
    #[arg(long)]
    pub all_frames: bool,
    /// Decode frames one after another instead of overlapping with the device.
    #[arg(long)]
    pub no_overlap: bool,
    /// Number of anchors K (default: the config's), for ablations.
    #[arg(long)]
    pub anchors: Option<usize>,
    /// Leave out the Gaussians' logits (V_voxel alone), for ablations.
    #[arg(long)]
    pub no_gaussians: bool,
    /// Storage of the feature maps: f32, or f16 (half the memory, f32 arithmetic;
    /// labels within SPEC §9's f16 tolerance).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: sphere::model::Precision,
    /// Label map: semantickitti or kitti360.
    #[arg(long, default_value = "semantickitti")]
    pub dataset: Dataset,
    #[command(flatten)]
    pub backend: BackendArgs,
}

fn load_config(args: &CompleteArgs, weights: &Weights) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(c) if c.ends_with(".json") => Config::read(std::path::Path::new(c))?,
        Some(c) => Config::named(c)?,
        None => weights
            .config
            .clone()
            .context("the weights carry no sphere.config metadata; pass --config")?,
    };
    if let Some(frames) = &args.frames {
        cfg.frames = frames.clone();
    }
    if let Some(k) = args.anchors {
        cfg.anchors = k;
    }
    Ok(Config::parse(&cfg.to_json(), "--frames/--anchors")?)
}

/// The weights of `--weights`, or the embedded default model.
pub fn load_weights(path: Option<&PathBuf>) -> anyhow::Result<Weights> {
    match path {
        Some(p) => Ok(Weights::read(p)?),
        None => {
            let bytes = sphere::assets::DEFAULT_MODEL.context(
                "this build has no embedded model (assets/model/small.safetensors); pass --weights",
            )?;
            Ok(Weights::from_bytes(bytes, "embedded model")?)
        }
    }
}

pub fn run_cli(args: &CompleteArgs) -> anyhow::Result<()> {
    let Some(data) = &args.data else {
        return super::demo::run(&super::demo::DemoArgs {
            out: args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("sphere-demo")),
            weights: args.weights.clone(),
            stereo: args.stereo,
            precision: args.precision,
            backend: args.backend.clone(),
        });
    };
    anyhow::ensure!(
        !args.sequences.is_empty(),
        "--sequences is required with --data"
    );
    let out = args.out.as_ref().context("--out is required with --data")?;
    run_job_and_finish(args, data, out)
}

/// Completes `args.sequences` of `data` into `out`, then reports (and scores with --eval).
pub fn run_job_and_finish(
    args: &CompleteArgs,
    data: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let result = complete_job(args, data, out)?;
    finish(args, data, out, result)
}

/// Runs the job; returns the frames and the summary.
fn complete_job(
    args: &CompleteArgs,
    data: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<(
    Vec<sphere::complete::job::JobFrame>,
    sphere::complete::Summary,
)> {
    let weights = load_weights(args.weights.as_ref())?;
    let cfg = load_config(args, &weights)?;
    let mut exports = Exports::default();
    for e in &args.export {
        match e.as_str() {
            "npy" => exports.npy = true,
            "ply" => exports.ply = true,
            other => anyhow::bail!("--export {other:?}: expected npy and/or ply"),
        }
    }
    let backend = args.backend.open()?;
    let depth = match args.depth.as_str() {
        _ if args.stereo => {
            let config = args.sgm.config(SgmConfig::for_points());
            eprintln!("stereo depth: {}", super::stereo::describe(&config));
            DepthSource::Stereo {
                backend: backend.clone(),
                config,
            }
        }
        "none" => DepthSource::None,
        "auto" => DepthSource::Root(data.to_path_buf()),
        dir => DepthSource::Root(PathBuf::from(dir)),
    };
    let mut frames = list_frames(data, &args.sequences, args.all_frames)?;
    if let Some(s) = &args.shard {
        let (i, n) = parse_shard(s).map_err(anyhow::Error::msg)?;
        frames = shard(frames, i, n);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if args.resume {
        let n = remove_stale_temp_files(out, &args.sequences);
        if n > 0 {
            eprintln!("removed {n} temporary files left by an interrupted run");
        }
    }

    eprintln!(
        "config {} on {}, {} frames",
        cfg.name,
        backend.name(),
        frames.len()
    );
    let options = EngineOptions {
        with_gaussians: !args.no_gaussians,
        precision: args.precision,
        ..Default::default()
    };
    let mut engine = Engine::new(&backend, &cfg, &weights, options)?;
    let loader = FrameLoader::new(data, &cfg, depth);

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
    let bar = ProgressBar::new(frames.len() as u64);
    if let Ok(style) = ProgressStyle::with_template(
        "{prefix} [{bar:40}] {pos}/{len} frames, {per_sec}, {eta} left",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix("completing");
    let opts = RunOptions {
        out: out.to_path_buf(),
        map: args.dataset.label_map(),
        exports,
        resume: args.resume,
        overlap: !args.no_overlap,
        stop: &stop,
    };
    let summary = run(&mut engine, loader, &frames, &opts, |_| bar.inc(1));
    bar.finish_and_clear();
    Ok((frames, summary))
}

/// Prints the summary, scores with `--eval`, and turns failures into the exit status.
fn finish(
    args: &CompleteArgs,
    data: &std::path::Path,
    out: &std::path::Path,
    (frames, summary): (
        Vec<sphere::complete::job::JobFrame>,
        sphere::complete::Summary,
    ),
) -> anyhow::Result<()> {
    let done = summary.done.len();
    println!(
        "{done} frames completed, {} skipped (already done), {} failed in {:.1} s ({:.2} frames/s)",
        summary.skipped,
        summary.failed.len(),
        summary.seconds,
        done as f64 / summary.seconds.max(1e-9)
    );
    let device: f64 = summary.stage_seconds.iter().sum();
    if device > 0.0 {
        println!("device time per stage (all frames):");
        for (name, s) in STAGES.iter().zip(&summary.stage_seconds) {
            println!("  {name:<34} {:>9.2} s {:>6.1}%", s, 100.0 * s / device);
        }
    }
    if args.eval && !summary.interrupted {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let map = args.dataset.label_map();
        // Every frame of this run (done now or earlier) that has voxel ground truth.
        let scored: Vec<FrameFiles> = frames
            .iter()
            .filter_map(|f| {
                let gt = Sequence::new(data, &f.sequence);
                let files = FrameFiles {
                    sequence: f.sequence.clone(),
                    frame: frame_name(f.frame),
                    gt_label: gt.voxels(f.frame, "label"),
                    gt_invalid: gt.voxels(f.frame, "invalid"),
                    prediction: Sequence::new(out, &f.sequence).prediction(f.frame),
                };
                (files.gt_label.exists() && files.prediction.exists()).then_some(files)
            })
            .collect();
        if scored.is_empty() {
            println!("--eval: no frames with voxel ground truth and a prediction");
        } else {
            let cm = evaluate_frames(&scored, map, &grid, |_| {})?;
            let report = Report::new(map, &args.sequences, scored.len(), &cm);
            print!("{}", report.to_text());
            report.write(out)?;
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
        anyhow::bail!("{} of {} frames failed", summary.failed.len(), frames.len());
    }
    Ok(())
}
