//! The bookkeeping of a `sphere complete` run: the deterministic `--shard i/n` split,
//! where each frame's outputs go, `--resume`'s clean-up, and the run record that ties an
//! output directory to its depth source and model.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::data::layout::{frame_name, Sequence};
use crate::data::{write_atomic, DataError};
pub use crate::input::JobFrame;

/// `--shard i/n`: frame k of the listing goes to shard `k mod n`.
pub fn shard(frames: Vec<JobFrame>, index: usize, count: usize) -> Vec<JobFrame> {
    frames
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % count == index)
        .map(|(_, f)| f)
        .collect()
}

/// A `--shard` value that is not `i/n` with `i < n`.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("--shard {given:?}{problem}")]
pub struct ShardError {
    pub given: String,
    pub problem: String,
}

/// Parses `i/n` with `i < n`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), ShardError> {
    let fail = |problem: String| ShardError {
        given: s.to_string(),
        problem,
    };
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| fail(" must be i/n, e.g. 0/4".into()))?;
    let number = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| fail(format!(": {t:?} is not a number")))
    };
    let (i, n) = (number(i)?, number(n)?);
    if n == 0 || i >= n {
        return Err(fail(" needs 0 <= i < n".into()));
    }
    Ok((i, n))
}

/// Where the outputs of a frame go under the output root.
pub struct Outputs {
    pub prediction: PathBuf,
    pub npy: PathBuf,
    pub ply: PathBuf,
}

pub fn outputs(out: &Path, f: &JobFrame) -> Outputs {
    let seq = Sequence::new(out, &f.sequence);
    let name = frame_name(f.frame);
    Outputs {
        prediction: seq.prediction(f.frame),
        npy: seq.dir.join("npy").join(format!("{name}.npy")),
        ply: seq.dir.join("ply").join(format!("{name}.ply")),
    }
}

/// Removes temporary files a killed run left next to its outputs (`.NAME.*.tmp`).
pub fn remove_stale_temp_files(out: &Path, sequences: &[String]) -> usize {
    let mut removed = 0;
    for s in sequences {
        for sub in ["predictions", "npy", "ply"] {
            let dir = Sequence::new(out, s).dir.join(sub);
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with('.')
                    && name.ends_with(".tmp")
                    && std::fs::remove_file(e.path()).is_ok()
                {
                    removed += 1;
                }
            }
        }
    }
    removed
}

/// What produced an output directory, written to `OUT/sphere-run.json` by
/// `sphere complete` and read by `sphere eval`, so scores always name their depth
/// source, and a resumed or sharded run cannot mix sources or models in one directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// `stereo`, `pseudo-lidar:DIR`, `velodyne` or `none`.
    pub depth_source: String,
    /// True for `velodyne`: the scores are LiDAR-assisted, not camera-only.
    pub lidar_assisted: bool,
    /// `semantickitti` or `kitti360`.
    pub dataset: String,
    /// The model's config (JSON, as in the weights' `sphere.config`).
    pub config: serde_json::Value,
}

/// The run record's file name under the output root.
pub const RUN_RECORD: &str = "sphere-run.json";

impl RunRecord {
    /// Reads `DIR/sphere-run.json`, `None` if there is none.
    pub fn read(dir: &Path) -> Result<Option<Self>, DataError> {
        let path = dir.join(RUN_RECORD);
        if !path.exists() {
            return Ok(None);
        }
        let text = crate::data::error::read_text(&path)?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| DataError::format(&path, format!("not a sphere run record: {e}")))
    }

    /// Writes the record into `dir`, or checks it against the one already there: a
    /// different depth source, dataset or model is an error naming the file.
    pub fn write_or_check(&self, dir: &Path) -> Result<(), DataError> {
        let path = dir.join(RUN_RECORD);
        if let Some(old) = Self::read(dir)? {
            let mut differ = Vec::new();
            if old.depth_source != self.depth_source {
                differ.push(format!(
                    "depth source {} (this run: {})",
                    old.depth_source, self.depth_source
                ));
            }
            if old.dataset != self.dataset {
                differ.push(format!(
                    "dataset {} (this run: {})",
                    old.dataset, self.dataset
                ));
            }
            if old.config != self.config {
                differ.push("another model config".to_string());
            }
            if !differ.is_empty() {
                return Err(DataError::format(
                    &path,
                    format!(
                        "this output directory holds a run with {}; use another --out, or remove it",
                        differ.join(", ")
                    ),
                ));
            }
            return Ok(());
        }
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        write_atomic(&path, text.as_bytes())
    }
}
