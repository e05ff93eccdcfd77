//! What the binary carries: the default model (when built with one) and the demo
//! sequence, in SemanticKITTI layout.

use std::path::Path;

use crate::data::write_atomic;
use crate::data::DataError;

/// The embedded default model: the `small` config trained on synthetic street scenes
/// (assets/model/MODEL_CARD.md).
#[cfg(embedded_model)]
pub const DEFAULT_MODEL: Option<&[u8]> = Some(include_bytes!("../assets/model/small.safetensors"));
#[cfg(not(embedded_model))]
pub const DEFAULT_MODEL: Option<&[u8]> = None;

/// The demo sequence's files, relative to the dataset root.
pub const DEMO_FILES: &[(&str, &[u8])] = &[
    (
        "sequences/00/calib.txt",
        include_bytes!("../assets/demo/sequences/00/calib.txt"),
    ),
    (
        "sequences/00/poses.txt",
        include_bytes!("../assets/demo/sequences/00/poses.txt"),
    ),
    (
        "sequences/00/image_2/000000.png",
        include_bytes!("../assets/demo/sequences/00/image_2/000000.png"),
    ),
    (
        "sequences/00/image_2/000001.png",
        include_bytes!("../assets/demo/sequences/00/image_2/000001.png"),
    ),
    (
        "sequences/00/image_2/000002.png",
        include_bytes!("../assets/demo/sequences/00/image_2/000002.png"),
    ),
    (
        "sequences/00/image_3/000000.png",
        include_bytes!("../assets/demo/sequences/00/image_3/000000.png"),
    ),
    (
        "sequences/00/image_3/000001.png",
        include_bytes!("../assets/demo/sequences/00/image_3/000001.png"),
    ),
    (
        "sequences/00/image_3/000002.png",
        include_bytes!("../assets/demo/sequences/00/image_3/000002.png"),
    ),
    (
        "sequences/00/depth/000000.png",
        include_bytes!("../assets/demo/sequences/00/depth/000000.png"),
    ),
    (
        "sequences/00/depth/000001.png",
        include_bytes!("../assets/demo/sequences/00/depth/000001.png"),
    ),
    (
        "sequences/00/depth/000002.png",
        include_bytes!("../assets/demo/sequences/00/depth/000002.png"),
    ),
    (
        "sequences/00/velodyne/000000.bin",
        include_bytes!("../assets/demo/sequences/00/velodyne/000000.bin"),
    ),
    (
        "sequences/00/velodyne/000001.bin",
        include_bytes!("../assets/demo/sequences/00/velodyne/000001.bin"),
    ),
    (
        "sequences/00/velodyne/000002.bin",
        include_bytes!("../assets/demo/sequences/00/velodyne/000002.bin"),
    ),
    (
        "sequences/00/voxels/000000.label",
        include_bytes!("../assets/demo/sequences/00/voxels/000000.label"),
    ),
    (
        "sequences/00/voxels/000000.invalid",
        include_bytes!("../assets/demo/sequences/00/voxels/000000.invalid"),
    ),
];

/// The bytes of one demo file by its path relative to the dataset root
/// (`sequences/00/image_2/000000.png`), for callers without a filesystem (the
/// browser page).
pub fn demo_file(rel: &str) -> Option<&'static [u8]> {
    DEMO_FILES.iter().find(|(p, _)| *p == rel).map(|(_, b)| *b)
}

/// The demo sequence's name.
pub const DEMO_SEQUENCE: &str = "00";

/// Writes the demo dataset under `root` (files already there with the same size are kept).
pub fn write_demo_dataset(root: &Path) -> Result<(), DataError> {
    for (rel, bytes) in DEMO_FILES {
        let path = root.join(rel);
        if std::fs::metadata(&path).is_ok_and(|m| m.len() == bytes.len() as u64) {
            continue;
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
        }
        write_atomic(&path, bytes)?;
    }
    Ok(())
}
