//! `sphere complete`: scene completion over whole sequences. A loader thread decodes
//! frame n+1 (PNG, points) while the device runs frame n; each prediction is written
//! atomically in the official submission layout; a bad frame is reported and skipped.

pub mod job;
pub mod record;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use thiserror::Error;

use crate::data::export::{write_npy, write_ply, PlyGeometry};
use crate::data::grid::{to_submission_grid, GridMismatch};
use crate::data::labelmap::LabelMap;
use crate::data::voxels::write_prediction;
use crate::data::DataError;
use crate::data::VoxelGrid;
use crate::input::FrameLoader;
use crate::model::stages::{stage_index, STAGES};
use crate::model::{Engine, EngineError, FrameInput};
use record::{outputs, JobFrame};

pub use job::{
    check_classes, load_weights, resolve_config, Job, JobError, JobResult, ModelChoice,
    PreparedJob, Sequences,
};
pub use record::{parse_shard, RunRecord, ShardError, RUN_RECORD};

/// What to write besides the submission `.label`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Exports {
    pub npy: bool,
    pub ply: bool,
}

/// How a run went.
#[derive(Debug, Default)]
pub struct Summary {
    pub done: Vec<JobFrame>,
    pub skipped: usize,
    pub failed: Vec<(JobFrame, String)>,
    pub interrupted: bool,
    /// Set when the run had to stop (the device was lost): the reason.
    pub fatal: Option<String>,
    pub seconds: f64,
    /// Device seconds per stage (STAGES order), summed over the frames.
    pub stage_seconds: Vec<f64>,
}

/// Why one frame of a run failed.
#[derive(Debug, Error)]
pub enum FrameError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Grid(#[from] GridMismatch),
}

/// Everything a run needs besides the engine and the frames.
pub struct RunOptions<'a> {
    pub out: PathBuf,
    pub map: &'static LabelMap,
    pub exports: Exports,
    /// Skip frames whose prediction exists.
    pub resume: bool,
    /// Decode the next frame while the device works (off: one after the other, to
    /// measure the gain).
    pub overlap: bool,
    pub stop: &'a AtomicBool,
}

fn write_frame(
    opts: &RunOptions,
    engine: &Engine,
    f: &JobFrame,
    labels: &[u8],
) -> Result<(), FrameError> {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let classes = to_submission_grid(labels, engine.config.output_grid, grid.dims)?;
    let o = outputs(&opts.out, f);
    for p in [&o.prediction, &o.npy, &o.ply] {
        if let Some(dir) = p.parent() {
            let wanted = (p == &o.prediction)
                || (p == &o.npy && opts.exports.npy)
                || (p == &o.ply && opts.exports.ply);
            if wanted {
                std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
            }
        }
    }
    if opts.exports.npy {
        write_npy(&o.npy, &grid, &classes)?;
    }
    if opts.exports.ply {
        write_ply(&o.ply, &grid, opts.map, &classes, PlyGeometry::Points)?;
    }
    // The submission file last: with --resume its presence means the frame is done.
    Ok(write_prediction(&o.prediction, &grid, opts.map, &classes)?)
}

/// Runs `engine` over `frames`, calling `progress(done_or_skipped)` after each frame.
pub fn run(
    engine: &mut Engine,
    mut loader: FrameLoader,
    frames: &[JobFrame],
    opts: &RunOptions,
    mut progress: impl FnMut(&JobFrame),
) -> Summary {
    let t0 = Instant::now();
    let mut summary = Summary {
        stage_seconds: vec![0.0; STAGES.len()],
        ..Default::default()
    };
    let todo: Vec<JobFrame> = frames
        .iter()
        .filter(|f| {
            let done = opts.resume && outputs(&opts.out, f).prediction.exists();
            if done {
                summary.skipped += 1;
                progress(f);
            }
            !done
        })
        .cloned()
        .collect();

    let mut handle = |summary: &mut Summary, f: JobFrame, input: Result<FrameInput, DataError>| {
        let result = input.map_err(FrameError::from).and_then(|input| {
            let pred = engine.run(&input).inspect_err(|e| {
                if e.is_device_lost() {
                    summary.fatal = Some(e.to_string());
                }
            })?;
            write_frame(opts, engine, &f, &pred.labels)
        });
        if let Some(p) = engine.profile() {
            for n in &p.nodes {
                summary.stage_seconds[stage_index(&n.name)] += n.seconds;
            }
        }
        match result {
            Ok(()) => summary.done.push(f.clone()),
            Err(e) => summary.failed.push((f.clone(), e.to_string())),
        }
        progress(&f);
    };

    if opts.overlap {
        std::thread::scope(|scope| {
            let (tx, rx) = mpsc::sync_channel(2);
            let list = todo.clone();
            let stop = opts.stop;
            scope.spawn(move || {
                for f in list {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let input = loader.load(&f);
                    if tx.send((f, input)).is_err() {
                        break;
                    }
                }
            });
            for (f, input) in rx {
                if opts.stop.load(Ordering::Relaxed) || summary.fatal.is_some() {
                    summary.interrupted = true;
                    break;
                }
                handle(&mut summary, f, input);
            }
        });
    } else {
        for f in todo {
            if opts.stop.load(Ordering::Relaxed) || summary.fatal.is_some() {
                summary.interrupted = true;
                break;
            }
            let input = loader.load(&f);
            handle(&mut summary, f, input);
        }
    }
    if opts.stop.load(Ordering::Relaxed) {
        summary.interrupted = true;
    }
    summary.seconds = t0.elapsed().as_secs_f64();
    summary
}
