//! File paths of the SemanticKITTI directory layout (SPEC §6), also used for
//! SSCBench-KITTI-360 predictions and ground truth:
//! `ROOT/sequences/SS/{image_2/NNNNNN.png, calib.txt, poses.txt, velodyne/NNNNNN.bin,
//! labels/NNNNNN.label, voxels/NNNNNN.{bin,invalid,occluded,label},
//! predictions/NNNNNN.label}`.
use std::path::{Path, PathBuf};

/// One sequence directory, `ROOT/sequences/SS`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sequence {
    /// The sequence directory itself.
    pub dir: PathBuf,
}

/// A frame number as its six-digit file stem, e.g. 5 -> "000005".
pub fn frame_name(frame: u32) -> String {
    format!("{frame:06}")
}

impl Sequence {
    /// `root/sequences/name`.
    pub fn new(root: &Path, name: &str) -> Sequence {
        Sequence {
            dir: root.join("sequences").join(name),
        }
    }

    /// `calib.txt`.
    pub fn calib(&self) -> PathBuf {
        self.dir.join("calib.txt")
    }

    /// `poses.txt`.
    pub fn poses(&self) -> PathBuf {
        self.dir.join("poses.txt")
    }

    /// `image_2/NNNNNN.png`, the left colour image.
    pub fn image(&self, frame: u32) -> PathBuf {
        self.file("image_2", frame, "png")
    }

    /// `image_3/NNNNNN.png`, the right colour image of the stereo pair.
    pub fn right_image(&self, frame: u32) -> PathBuf {
        self.file("image_3", frame, "png")
    }

    /// `depth/NNNNNN.png`, a cam2 depth map (16-bit, metres x 256).
    pub fn depth(&self, frame: u32) -> PathBuf {
        self.file("depth", frame, "png")
    }

    /// `velodyne/NNNNNN.bin`.
    pub fn velodyne(&self, frame: u32) -> PathBuf {
        self.file("velodyne", frame, "bin")
    }

    /// `labels/NNNNNN.label` (point-wise labels).
    pub fn point_labels(&self, frame: u32) -> PathBuf {
        self.file("labels", frame, "label")
    }

    /// `voxels/NNNNNN.EXT`, EXT one of `bin`, `invalid`, `occluded`, `label`.
    pub fn voxels(&self, frame: u32, ext: &str) -> PathBuf {
        self.file("voxels", frame, ext)
    }

    /// `predictions/NNNNNN.label`, the official submission file.
    pub fn prediction(&self, frame: u32) -> PathBuf {
        self.file("predictions", frame, "label")
    }

    fn file(&self, sub: &str, frame: u32, ext: &str) -> PathBuf {
        self.dir
            .join(sub)
            .join(format!("{}.{ext}", frame_name(frame)))
    }
}
