//! Confusion matrix and the official completion metrics (SPEC §7).
//!
//! [`confusion`] accumulates a split, [`metrics`] turns it into IoU / mIoU / SC scores as
//! semantic-kitti-api's `evaluate_completion.py` does, [`split`] walks the official
//! directory layout and [`report`] formats the result.
pub mod confusion;
pub mod metrics;
pub mod report;
pub mod split;

pub use confusion::ConfusionMatrix;
pub use metrics::Scores;
pub use report::Report;
pub use split::{
    evaluate_frames, frame_files, list_frames, score, EvalError, FrameFiles, ScoreSequences,
};
