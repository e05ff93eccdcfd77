//! `poses.txt`: one cam0 -> world pose a line, 12 numbers of a 3x4 row-major matrix.
use std::path::Path;

use super::atomic::write_atomic;
use super::calib::{parse_mat34, to_mat4, Mat4};
use super::error::{read_text, DataError};

/// Reads `poses.txt` as 4x4 matrices, one per frame. Blank lines are skipped.
pub fn read_poses(path: &Path) -> Result<Vec<Mat4>, DataError> {
    parse_poses(&read_text(path)?, path)
}

/// Parses poses text; `path` only names the source in errors.
pub fn parse_poses(text: &str, path: &Path) -> Result<Vec<Mat4>, DataError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| parse_mat34(l, path, n + 1, "pose").map(to_mat4))
        .collect()
}

/// Writes poses (the top 3 rows of each) atomically, 12 numbers a line.
pub fn write_poses(path: &Path, poses: &[Mat4]) -> Result<(), DataError> {
    let mut text = String::new();
    for pose in poses {
        let nums: Vec<String> = pose[..3]
            .iter()
            .flatten()
            .map(|v| format!("{v:e}"))
            .collect();
        text.push_str(&nums.join(" "));
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}
