//! Which frames a `sphere complete` run predicts: the listing of a KITTI-layout
//! dataset, the deterministic `--shard i/n` split, and `--resume`.

use std::path::{Path, PathBuf};

use crate::data::layout::{frame_name, Sequence};
use crate::data::DataError;

/// One frame to predict.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct JobFrame {
    pub sequence: String,
    pub frame: u32,
}

/// Rejects sequence names that could leave the output directory.
pub fn check_sequence_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
        && !name.contains("..");
    if ok {
        Ok(())
    } else {
        Err(format!(
            "sequence name {name:?} is not a plain directory name"
        ))
    }
}

/// Sorted frame numbers of the `NNNNNN.EXT` files in `dir`.
pub fn frame_numbers(dir: &Path, ext: &str) -> Result<Vec<u32>, DataError> {
    let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut out = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DataError::io(dir, e))?.path();
        if path.extension().is_some_and(|e| e == ext) {
            if let Some(n) = path
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse::<u32>().ok())
            {
                out.push(n);
            }
        }
    }
    out.sort_unstable();
    Ok(out)
}

/// The frames of `sequences` under `root`: those with voxel ground truth
/// (`voxels/*.label` or `.bin`, every 5th frame in SemanticKITTI) when the sequence has
/// a voxels directory and `all_frames` is off, else every `image_2/*.png`.
pub fn list_frames(
    root: &Path,
    sequences: &[String],
    all_frames: bool,
) -> Result<Vec<JobFrame>, DataError> {
    let mut out = Vec::new();
    for name in sequences {
        check_sequence_name(name).map_err(|m| DataError::format(root, m))?;
        let seq = Sequence::new(root, name);
        let images = frame_numbers(&seq.dir.join("image_2"), "png")?;
        if images.is_empty() {
            return Err(DataError::format(
                &seq.dir.join("image_2"),
                "no .png images",
            ));
        }
        let voxels = seq.dir.join("voxels");
        let frames = if !all_frames && voxels.is_dir() {
            let mut v = frame_numbers(&voxels, "label")?;
            v.extend(frame_numbers(&voxels, "bin")?);
            v.sort_unstable();
            v.dedup();
            v.retain(|f| images.binary_search(f).is_ok());
            if v.is_empty() {
                images
            } else {
                v
            }
        } else {
            images
        };
        out.extend(frames.into_iter().map(|frame| JobFrame {
            sequence: name.clone(),
            frame,
        }));
    }
    Ok(out)
}

/// `--shard i/n`: frame k of the listing goes to shard `k mod n`.
pub fn shard(frames: Vec<JobFrame>, index: usize, count: usize) -> Vec<JobFrame> {
    frames
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % count == index)
        .map(|(_, f)| f)
        .collect()
}

/// Parses `i/n` with `i < n`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s:?} must be i/n, e.g. 0/4"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .map_err(|_| format!("--shard {s:?}: {i:?} is not a number"))?,
        n.trim()
            .parse()
            .map_err(|_| format!("--shard {s:?}: {n:?} is not a number"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("--shard {s:?} needs 0 <= i < n"));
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
