//! `sphere complete`: scene completion over whole sequences, written in the official
//! submission layout.
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use sphere::complete::{parse_shard, Job, ModelChoice, Sequences};
use sphere::data::Dataset;
use sphere::input::{DepthChoice, Split};
use sphere::stereo::SgmConfig;

use super::common::BackendArgs;
use super::run_job::run_and_report;
use super::stereo::SgmArgs;

#[derive(Args, Debug)]
pub struct CompleteArgs {
    /// Dataset root, SemanticKITTI (ROOT/sequences/SS/...) or SSCBench-KITTI-360
    /// (ROOT/data_2d_raw/SEQ/...). Without it, the embedded model runs on the embedded
    /// demo sequence (`sphere demo`).
    #[arg(long, value_name = "ROOT")]
    pub data: Option<PathBuf>,
    /// Sequences to complete, comma-separated: directory names, or short names (`8`;
    /// `06` for 2013_05_28_drive_0006_sync).
    #[arg(
        long,
        value_name = "SS,..",
        value_delimiter = ',',
        conflicts_with = "split"
    )]
    pub sequences: Vec<String>,
    /// An official split instead of --sequences: SemanticKITTI train 00-07,09,10 / val
    /// 08 / test 11-21; KITTI-360 train 00,02,03,04,05,07,10 / val 06 / test 09.
    #[arg(long, value_enum)]
    pub split: Option<Split>,
    /// Output root: OUT/sequences/SEQ/predictions/NNNNNN.label.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Config: a shipped name (full, full-kitti360, small, tiny) or a JSON file. Default:
    /// the weights' own; given with weights that carry one, it must agree with it.
    #[arg(long)]
    pub config: Option<String>,
    /// Weights (safetensors, SPEC §5 names; default: the embedded model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Temporal frame offsets, comma-separated (default: the config's), e.g. 0,-3,-6.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub frames: Option<Vec<i64>>,
    /// Depth source: `stereo` (the built-in matcher on the left/right pair), a
    /// pseudo-LiDAR or depth folder (DIR/sequences/SS/NNNNNN.bin, DIR/SEQ/NNNNNN.bin,
    /// DIR/sequences/SS/velodyne/NNNNNN.bin, DIR/sequences/SS/depth/NNNNNN.png),
    /// `velodyne` (the LiDAR scan: LiDAR-assisted scores) or `none`. Default: stereo
    /// where the right images exist (camera-only).
    #[arg(long, value_name = "stereo|DIR|velodyne|none")]
    pub depth: Option<DepthChoice>,
    #[command(flatten)]
    pub sgm: SgmArgs,
    /// Also write npy and/or ply per frame (OUT/sequences/SEQ/{npy,ply}/).
    #[arg(long, value_delimiter = ',')]
    pub export: Vec<String>,
    /// Score the predictions against the voxel ground truth at the end.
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
    /// Encode every view again instead of reusing the features of images that earlier
    /// frames encoded (the same labels; to measure the reuse).
    #[arg(long)]
    pub no_image_reuse: bool,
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
    /// Label map: semantickitti or kitti360 (default: the root's layout's).
    #[arg(long)]
    pub dataset: Option<Dataset>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

impl CompleteArgs {
    /// The library job these arguments ask for, on dataset root `data` into `out`.
    pub fn job(&self, data: &Path, out: &Path) -> anyhow::Result<Job> {
        let sequences = match self.split {
            Some(s) => Sequences::Split(s),
            None => Sequences::Names(self.sequences.clone()),
        };
        let mut job = Job::new(data, sequences, out);
        job.model = ModelChoice {
            weights: self.weights.clone(),
            config: self.config.clone(),
            frames: self.frames.clone(),
            anchors: self.anchors,
        };
        job.depth = self.depth.clone().unwrap_or_default();
        job.sgm = self.sgm.config(SgmConfig::for_points());
        for e in &self.export {
            match e.as_str() {
                "npy" => job.exports.npy = true,
                "ply" => job.exports.ply = true,
                other => anyhow::bail!("--export {other:?}: expected npy and/or ply"),
            }
        }
        if let Some(s) = &self.shard {
            job.shard = Some(parse_shard(s)?);
        }
        job.resume = self.resume;
        job.all_frames = self.all_frames;
        job.overlap = !self.no_overlap;
        job.reuse_images = !self.no_image_reuse;
        job.with_gaussians = !self.no_gaussians;
        job.precision = self.precision;
        job.dataset = self.dataset;
        Ok(job)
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
            depth: args.depth.clone(),
            precision: args.precision,
            backend: args.backend.clone(),
        });
    };
    anyhow::ensure!(
        !args.sequences.is_empty() || args.split.is_some(),
        "--sequences or --split is required with --data"
    );
    let out = args.out.as_ref().context("--out is required with --data")?;
    run_and_report(&args.job(data, out)?, &args.backend, args.eval)
}
