//! Scoring a split laid out as the official completion evaluator expects: ground truth
//! `GT/sequences/SS/voxels/NNNNNN.{label,invalid}` (or the SSCBench-KITTI-360 tree,
//! `GT/data_2d_raw/SEQ/voxels/`), predictions `PRED/sequences/SEQ/predictions/NNNNNN.label`
//! (uint16 raw ids).
use std::path::{Path, PathBuf};

use crate::data::layout::{frame_name, Sequence};
use crate::data::voxels::{read_completion_target, read_mask, read_voxel_labels};
use crate::data::{DataError, LabelMap, VoxelGrid};
use crate::input::{DatasetRoot, SequenceFiles};

use super::confusion::{ConfusionMatrix, FrameError};

/// Why a split could not be scored.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Data(#[from] DataError),
    /// A ground-truth frame has no prediction file.
    #[error("{}: missing prediction for ground truth {} ({missing} of {total} frames have no prediction)", .path.display(), .gt.display())]
    MissingPrediction {
        path: PathBuf,
        gt: PathBuf,
        missing: usize,
        total: usize,
    },
    /// No ground-truth `.label` file in the given sequences.
    #[error("{}: no ground-truth voxel .label files", .dir.display())]
    NoFrames { dir: PathBuf },
    /// A frame whose arrays do not fit together.
    #[error("{}: {source}", .path.display())]
    Frame {
        path: PathBuf,
        #[source]
        source: FrameError,
    },
}

/// The files of one frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameFiles {
    /// Sequence directory name, e.g. "08".
    pub sequence: String,
    /// Frame name without extension, e.g. "000000".
    pub frame: String,
    /// Ground-truth raw labels `.label`.
    pub gt_label: PathBuf,
    /// Ground-truth `.invalid` mask.
    pub gt_invalid: PathBuf,
    /// Prediction `.label` (raw ids).
    pub prediction: PathBuf,
}

/// The files of `frame` of the ground-truth sequence `gt`, with its prediction under
/// `pred_root` (`PRED/sequences/SEQ/predictions/NNNNNN.label`).
pub fn frame_files(gt: &SequenceFiles, pred_root: &Path, frame: u32) -> FrameFiles {
    FrameFiles {
        sequence: gt.name.clone(),
        frame: frame_name(frame),
        gt_label: gt.voxels(frame, "label"),
        gt_invalid: gt.voxels(frame, "invalid"),
        prediction: Sequence::new(pred_root, &gt.name).prediction(frame),
    }
}

/// Lists the frames of `sequences` (full or short names) of the ground truth `gt`:
/// every voxel `.label`, sorted, paired with its prediction. Fails if a sequence has no
/// ground truth or if any prediction file is missing (naming the first one).
pub fn list_frames(
    gt: &DatasetRoot,
    pred_root: &Path,
    sequences: &[String],
) -> Result<Vec<FrameFiles>, EvalError> {
    let mut frames = Vec::new();
    for name in sequences {
        let seq = gt.sequence(name)?;
        let numbers = seq.voxels.clone().scan()?;
        if numbers.is_empty() {
            return Err(EvalError::NoFrames {
                dir: seq.voxels.dir.clone(),
            });
        }
        frames.extend(numbers.into_iter().map(|f| frame_files(&seq, pred_root, f)));
    }
    let missing: Vec<&FrameFiles> = frames.iter().filter(|f| !f.prediction.is_file()).collect();
    if let Some(first) = missing.first() {
        return Err(EvalError::MissingPrediction {
            path: first.prediction.clone(),
            gt: first.gt_label.clone(),
            missing: missing.len(),
            total: frames.len(),
        });
    }
    Ok(frames)
}

/// Adds one frame to `cm`: ground truth through the completion rule, prediction through
/// `learning_map`, scored where gt != 255 and the voxel is not invalid.
///
/// A predicted raw id whose class is 0 (e.g. 52, other-structure) counts as empty, as
/// SPEC §7 says; the official script would map it to 255 and fail on it.
pub fn add_frame(
    cm: &mut ConfusionMatrix,
    files: &FrameFiles,
    map: &LabelMap,
    grid: &VoxelGrid,
) -> Result<(), EvalError> {
    let gt = read_completion_target(&files.gt_label, grid, map)?;
    let invalid = read_mask(&files.gt_invalid, grid)?;
    let pred_raw = read_voxel_labels(&files.prediction, grid)?;
    let pred = map.to_classes(&pred_raw, &files.prediction)?;
    cm.add_frame(&pred, &gt, &invalid)
        .map_err(|source| EvalError::Frame {
            path: files.prediction.clone(),
            source,
        })
}

/// Scores every frame into one confusion matrix (never averaging per frame), calling
/// `on_frame` after each.
pub fn evaluate_frames(
    frames: &[FrameFiles],
    map: &LabelMap,
    grid: &VoxelGrid,
    mut on_frame: impl FnMut(&FrameFiles),
) -> Result<ConfusionMatrix, EvalError> {
    let mut cm = ConfusionMatrix::new(map.num_classes());
    for files in frames {
        add_frame(&mut cm, files, map, grid)?;
        on_frame(files);
    }
    Ok(cm)
}

/// Which sequences of a ground-truth root to score.
#[derive(Clone, Debug)]
pub enum ScoreSequences {
    /// Sequences by full or short name.
    Names(Vec<String>),
    /// An official split of the root's dataset.
    Split(crate::input::Split),
}

/// Scores the predictions under `pred_root` (the ground-truth root when None, as the
/// official evaluator does) against the ground truth of `sequences`: what `sphere eval`
/// reports. `dataset` overrides the label map of the root's layout; the depth source
/// comes from the prediction root's run record when it has one. Calls `on_frame(done,
/// total)` after each frame.
pub fn score(
    gt_root: &Path,
    pred_root: Option<&Path>,
    sequences: &ScoreSequences,
    dataset: Option<crate::data::Dataset>,
    mut on_frame: impl FnMut(usize, usize),
) -> Result<super::Report, EvalError> {
    let gt = DatasetRoot::open(gt_root, dataset)?;
    let map = gt.dataset.label_map();
    let names = match sequences {
        ScoreSequences::Names(n) => n.clone(),
        ScoreSequences::Split(s) => crate::input::split_sequences(gt.dataset, *s),
    };
    let pred_root = pred_root.unwrap_or(gt_root);
    let frames = list_frames(&gt, pred_root, &names)?;
    let record = crate::complete::RunRecord::read(pred_root)?;
    // Eval only reads file sizes from the grid; both datasets use 256 x 256 x 32.
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let mut done = 0;
    let cm = evaluate_frames(&frames, map, &grid, |_| {
        done += 1;
        on_frame(done, frames.len());
    })?;
    let mut scored: Vec<String> = frames.iter().map(|f| f.sequence.clone()).collect();
    scored.dedup();
    let mut report = super::Report::new(map, &scored, frames.len(), &cm);
    if let Some(r) = &record {
        report = report.with_depth_source(&r.depth_source);
    }
    Ok(report)
}
