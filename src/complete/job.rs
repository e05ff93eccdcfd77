//! A scene-completion job as a library value: which frames of which dataset, with which
//! model and depth source, into which output root. `sphere complete` and `sphere demo`
//! both build one. [`Job::prepare`] checks everything before any frame is run (model,
//! classes, sequences, every frame's depth file, the output's run record),
//! [`PreparedJob::run`] completes the frames, and [`JobResult::score`] applies the
//! official metrics to what the job wrote.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use thiserror::Error;

use super::record::{remove_stale_temp_files, shard, RunRecord};
use super::{run, Exports, RunOptions, Summary};
use crate::backend::Backend;
use crate::data::{DataError, Dataset, VoxelGrid};
use crate::eval::{evaluate_frames, frame_files, EvalError, FrameFiles, Report};
use crate::input::{
    list_frames, open_sequences, split_sequences, DatasetRoot, DepthChoice, DepthSource,
    FrameLoader, JobFrame, SequenceFiles, Split, StereoSetup,
};
use crate::model::{
    Config, ConfigError, Engine, EngineError, EngineOptions, Precision, Weights, WeightsError,
};
use crate::stereo::SgmConfig;

/// Why a job could not be prepared or scored.
#[derive(Debug, Error)]
pub enum JobError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A request that cannot be met as asked (a model that disagrees with its config
    /// or with the dataset's classes, weights without a config).
    #[error("{0}")]
    Request(String),
}

/// Which sequences a job completes.
#[derive(Clone, Debug)]
pub enum Sequences {
    /// Directory names or short names (`8`; `06` for 2013_05_28_drive_0006_sync).
    Names(Vec<String>),
    /// An official split of the dataset.
    Split(Split),
}

/// The model of a job: weights (the embedded model when `None`), and the config
/// fields a run may change.
#[derive(Clone, Debug, Default)]
pub struct ModelChoice {
    pub weights: Option<PathBuf>,
    /// A shipped config name or a JSON file; it must agree with the config the
    /// weights carry (apart from the run-time fields).
    pub config: Option<String>,
    /// Temporal frame offsets instead of the config's.
    pub frames: Option<Vec<i64>>,
    /// Number of anchors K instead of the config's.
    pub anchors: Option<usize>,
}

/// The weights at `path`, or the embedded default model.
pub fn load_weights(path: Option<&Path>) -> Result<Weights, JobError> {
    match path {
        Some(p) => Ok(Weights::read(p)?),
        None => {
            let bytes = crate::assets::DEFAULT_MODEL.ok_or_else(|| {
                JobError::Request(
                    "this build has no embedded model (assets/model/small.safetensors); pass \
                     --weights"
                        .into(),
                )
            })?;
            Ok(Weights::from_bytes(bytes, "embedded model")?)
        }
    }
}

/// The config of a run: `model.config` (which must agree with the weights' own, apart
/// from the run-time fields), else the weights'; then the frames and anchors asked for.
pub fn resolve_config(model: &ModelChoice, weights: &Weights) -> Result<Config, JobError> {
    let mut cfg = match &model.config {
        Some(c) => {
            let cfg = if c.ends_with(".json") {
                Config::read(Path::new(c))?
            } else {
                Config::named(c)?
            };
            if let Some(own) = &weights.config {
                let differ = cfg.differing_fields(own);
                if !differ.is_empty() {
                    return Err(JobError::Request(format!(
                        "--config {c} disagrees with the config the weights carry (\"{}\") in: \
                         {}. Leave out --config to run the weights' own (--frames and \
                         --anchors may still change those fields)",
                        own.name,
                        differ
                            .iter()
                            .map(|f| format!(
                                "{f} ({} here, {} in the weights)",
                                cfg.to_value()[f.as_str()],
                                own.to_value()[f.as_str()]
                            ))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
            }
            cfg
        }
        None => weights.config.clone().ok_or_else(|| {
            JobError::Request("the weights carry no sphere.config metadata; pass --config".into())
        })?,
    };
    if let Some(frames) = &model.frames {
        cfg.frames = frames.clone();
    }
    if let Some(k) = model.anchors {
        cfg.anchors = k;
    }
    Ok(Config::parse(&cfg.to_json(), "--frames/--anchors")?)
}

/// Checks that the model predicts the dataset's classes.
pub fn check_classes(cfg: &Config, data: &DatasetRoot) -> Result<(), JobError> {
    let map = data.dataset.label_map();
    if cfg.classes != map.num_classes() {
        return Err(JobError::Request(format!(
            "the model (config {}) predicts {} classes, but {} has {}: use a model trained \
             for it (config full-kitti360 for SSCBench-KITTI-360), or pass --dataset",
            cfg.name,
            cfg.classes,
            map.dataset,
            map.num_classes()
        )));
    }
    Ok(())
}

/// The sequence names a job's [`Sequences`] stand for in `data`.
pub fn sequence_names(sequences: &Sequences, data: &DatasetRoot) -> Vec<String> {
    match sequences {
        Sequences::Split(s) => split_sequences(data.dataset, *s),
        Sequences::Names(n) => n.clone(),
    }
}

/// A scene-completion job over whole sequences.
#[derive(Clone, Debug)]
pub struct Job {
    /// Dataset root (SemanticKITTI or SSCBench-KITTI-360 layout).
    pub data: PathBuf,
    pub sequences: Sequences,
    /// Output root: OUT/sequences/SEQ/predictions/NNNNNN.label.
    pub out: PathBuf,
    pub model: ModelChoice,
    pub depth: DepthChoice,
    /// The stereo matcher's settings when the depth source is stereo.
    pub sgm: SgmConfig,
    pub exports: Exports,
    /// Only shard i of n (frames k with k mod n = i).
    pub shard: Option<(usize, usize)>,
    /// Skip frames whose prediction exists.
    pub resume: bool,
    /// Every image, not only the frames with voxel ground truth.
    pub all_frames: bool,
    /// Decode the next frame while the device runs the current one.
    pub overlap: bool,
    /// Reuse the encoded features of images earlier frames read (`EngineOptions`).
    pub reuse_images: bool,
    /// Add the Gaussians' logits (off: V_voxel alone, an ablation).
    pub with_gaussians: bool,
    pub precision: Precision,
    /// Label map (default: the root's layout's).
    pub dataset: Option<Dataset>,
}

impl Job {
    /// A job with the defaults of `sphere complete`: the embedded model, camera-only
    /// depth, the frames with voxel ground truth, overlapped loading.
    pub fn new(data: impl Into<PathBuf>, sequences: Sequences, out: impl Into<PathBuf>) -> Self {
        Self {
            data: data.into(),
            sequences,
            out: out.into(),
            model: ModelChoice::default(),
            depth: DepthChoice::default(),
            sgm: SgmConfig::for_points(),
            exports: Exports::default(),
            shard: None,
            resume: false,
            all_frames: false,
            overlap: true,
            reuse_images: true,
            with_gaussians: true,
            precision: Precision::default(),
            dataset: None,
        }
    }

    /// Loads the model and the dataset's listing, resolves and checks the depth source
    /// for every frame, writes (or checks) the output's run record and builds the
    /// engine on `backend`: everything that can fail before the first frame.
    pub fn prepare(&self, backend: &Backend) -> Result<PreparedJob, JobError> {
        let weights = load_weights(self.model.weights.as_deref())?;
        let config = resolve_config(&self.model, &weights)?;
        let data = DatasetRoot::open(&self.data, self.dataset)?;
        check_classes(&config, &data)?;
        let sequences = open_sequences(&data, &sequence_names(&self.sequences, &data))?;
        let mut frames = list_frames(&sequences, self.all_frames)?;
        if let Some((i, n)) = self.shard {
            frames = shard(frames, i, n);
        }
        let depth = DepthSource::resolve(&self.depth, &data, &sequences, || {
            Ok(StereoSetup {
                backend: backend.clone(),
                config: self.sgm,
            })
        })?;
        depth.check_frames(&sequences, &frames)?;

        std::fs::create_dir_all(&self.out).map_err(|e| DataError::io(&self.out, e))?;
        RunRecord {
            depth_source: depth.label(),
            lidar_assisted: depth.lidar_assisted(),
            dataset: data.dataset.as_str().to_string(),
            config: config.to_value(),
        }
        .write_or_check(&self.out)?;
        let names: Vec<String> = sequences.iter().map(|s| s.name.clone()).collect();
        let removed_temp_files = if self.resume {
            remove_stale_temp_files(&self.out, &names)
        } else {
            0
        };
        let options = EngineOptions {
            with_gaussians: self.with_gaussians,
            precision: self.precision,
            reuse_images: self.reuse_images,
            ..Default::default()
        };
        let engine = Engine::new(backend, &config, &weights, options)?;
        let loader = FrameLoader::new(&data, &config, depth);
        Ok(PreparedJob {
            config,
            data,
            sequences,
            frames,
            removed_temp_files,
            backend_name: backend.name(),
            engine,
            loader,
            out: self.out.clone(),
            exports: self.exports,
            resume: self.resume,
            overlap: self.overlap,
        })
    }
}

/// A job whose model, frames and depth source are checked and whose engine is built.
pub struct PreparedJob {
    pub config: Config,
    pub data: DatasetRoot,
    pub sequences: Vec<SequenceFiles>,
    pub frames: Vec<JobFrame>,
    /// Temporary files of an interrupted run that `resume` removed.
    pub removed_temp_files: usize,
    pub backend_name: String,
    engine: Engine,
    loader: FrameLoader,
    out: PathBuf,
    exports: Exports,
    resume: bool,
    overlap: bool,
}

impl PreparedJob {
    pub fn depth(&self) -> &DepthSource {
        self.loader.depth()
    }

    pub fn sequence_names(&self) -> Vec<String> {
        self.sequences.iter().map(|s| s.name.clone()).collect()
    }

    /// Completes the frames, calling `progress` after each (done or skipped); `stop`
    /// ends the run after the current frame.
    pub fn run(mut self, stop: &AtomicBool, progress: impl FnMut(&JobFrame)) -> JobResult {
        let depth_label = self.depth().label();
        let opts = RunOptions {
            out: self.out.clone(),
            map: self.data.dataset.label_map(),
            exports: self.exports,
            resume: self.resume,
            overlap: self.overlap,
            stop,
        };
        let summary = run(&mut self.engine, self.loader, &self.frames, &opts, progress);
        JobResult {
            data: self.data,
            sequences: self.sequences,
            frames: self.frames,
            depth_label,
            out: self.out,
            summary,
        }
    }
}

/// What a finished job did.
pub struct JobResult {
    pub data: DatasetRoot,
    pub sequences: Vec<SequenceFiles>,
    pub frames: Vec<JobFrame>,
    /// The run record's depth source (`stereo`, `pseudo-lidar:DIR`, `velodyne`, `none`).
    pub depth_label: String,
    pub out: PathBuf,
    pub summary: Summary,
}

impl JobResult {
    /// The official metrics over every frame of the job (completed now or earlier) that
    /// has voxel ground truth and a prediction; `None` when there is none.
    pub fn score(&self) -> Result<Option<Report>, JobError> {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let map = self.data.dataset.label_map();
        let scored: Vec<FrameFiles> = self
            .frames
            .iter()
            .filter_map(|f| {
                let seq = self.sequences.iter().find(|s| s.name == f.sequence)?;
                let files = frame_files(seq, &self.out, f.frame);
                (files.gt_label.exists() && files.prediction.exists()).then_some(files)
            })
            .collect();
        if scored.is_empty() {
            return Ok(None);
        }
        let cm = evaluate_frames(&scored, map, &grid, |_| {})?;
        let names: Vec<String> = self.sequences.iter().map(|s| s.name.clone()).collect();
        Ok(Some(
            Report::new(map, &names, scored.len(), &cm).with_depth_source(&self.depth_label),
        ))
    }
}
