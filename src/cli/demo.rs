//! `sphere demo` (also `sphere complete` without `--data`): the embedded model on the
//! embedded demo sequence — predictions, scores and a picture.
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use sphere::assets::{write_demo_dataset, DEMO_SEQUENCE};
use sphere::complete::{Job, Sequences, RUN_RECORD};
use sphere::data::image::write_rgb_png;
use sphere::data::layout::Sequence;
use sphere::data::voxels::{read_completion_target, read_voxel_labels};
use sphere::data::{Dataset, VoxelGrid, SEMANTIC_KITTI};
use sphere::viewer::bev::{birds_eye, side_by_side};

use sphere::input::DepthChoice;

use super::common::BackendArgs;
use super::run_job::run_and_report;

#[derive(Args, Debug, Clone)]
pub struct DemoArgs {
    /// Where the demo input, predictions, scores and picture go.
    #[arg(long, default_value = "sphere-demo")]
    pub out: PathBuf,
    /// Weights to use instead of the embedded model.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Depth source (as `sphere complete --depth`): stereo (the default: the embedded
    /// stereo pairs, camera-only), velodyne (the demo's simulated scans, what the
    /// embedded model was trained with), a folder, or none.
    #[arg(long, value_name = "stereo|DIR|velodyne|none")]
    pub depth: Option<DepthChoice>,
    /// Storage of the feature maps: f32, or f16 (f32 arithmetic).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: sphere::model::Precision,
    #[command(flatten)]
    pub backend: BackendArgs,
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let input = args.out.join("input");
    write_demo_dataset(&input)?;
    // The demo rewrites every frame, so an earlier demo's run record (perhaps of
    // another depth source) goes with it.
    let record = args.out.join(RUN_RECORD);
    if record.exists() {
        std::fs::remove_file(&record).with_context(|| format!("removing {}", record.display()))?;
    }
    println!("demo sequence written to {}", input.display());
    let mut job = Job::new(
        &input,
        Sequences::Names(vec![DEMO_SEQUENCE.to_string()]),
        &args.out,
    );
    job.model.weights = args.weights.clone();
    job.depth = args.depth.clone().unwrap_or_default();
    job.all_frames = true;
    job.precision = args.precision;
    job.dataset = Some(Dataset::SemanticKitti);
    run_and_report(&job, &args.backend, true)?;

    // Picture of frame 0: prediction | ground truth, seen from above.
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let pred_path = Sequence::new(&args.out, DEMO_SEQUENCE).prediction(0);
    let pred = SEMANTIC_KITTI.to_classes(&read_voxel_labels(&pred_path, &grid)?, &pred_path)?;
    let gt_seq = Sequence::new(&input, DEMO_SEQUENCE);
    let gt = read_completion_target(&gt_seq.voxels(0, "label"), &grid, &SEMANTIC_KITTI)?;
    let picture = side_by_side(
        &[
            birds_eye(&pred, grid.dims, &SEMANTIC_KITTI, 2),
            birds_eye(&gt, grid.dims, &SEMANTIC_KITTI, 2),
        ],
        16,
    );
    let png = args.out.join("demo.png");
    write_rgb_png(&png, &picture)?;
    println!(
        "picture (bird's-eye view, prediction left, ground truth right): {}",
        png.display()
    );
    Ok(())
}
