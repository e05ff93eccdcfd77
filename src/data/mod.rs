//! KITTI / SemanticKITTI / SSCBench-KITTI-360 readers and writers (SPEC §6).
//!
//! One module per file family; every reader checks sizes and contents and fails with a
//! [`DataError`] that names the file, and every writer goes through [`atomic`], so a
//! crash never leaves a half-written file.
pub mod atomic;
pub mod calib;
pub mod error;
pub mod export;
pub mod grid;
pub mod image;
pub mod kitti360;
pub mod labelmap;
pub mod layout;
pub mod points;
pub mod poses;
pub mod voxels;

pub use atomic::{write_atomic, write_atomic_with};
pub use calib::{Calib, Intrinsics, Mat34, Mat4};
pub use error::DataError;
pub use grid::VoxelGrid;
pub use labelmap::{Dataset, LabelMap, IGNORE, KITTI360, SEMANTIC_KITTI};
pub use layout::Sequence;
