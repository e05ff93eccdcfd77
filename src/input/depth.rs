//! Where the depth branch's points come from (SPEC §4.3, §6). The default is
//! camera-only: stereo matching of the frame's own pair. A pseudo-LiDAR folder is taken
//! in the layouts the reference pipelines write; the dataset's LiDAR only when asked
//! for, and every score then says so.
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::frames::JobFrame;
use super::layout::{DatasetRoot, FrameDir, SequenceFiles};
use crate::backend::Backend;
use crate::data::DataError;
use crate::stereo::SgmConfig;

/// What `--depth` asked for.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum DepthChoice {
    /// Not given: stereo where every sequence has right images, else an error that
    /// lists the choices.
    #[default]
    Default,
    /// `stereo`: semi-global matching of the left and right images.
    Stereo,
    /// `velodyne`: the dataset's own LiDAR scans (LiDAR-assisted).
    Velodyne,
    /// `none`: an empty occupancy prior.
    None,
    /// Any other value: a pseudo-LiDAR or depth folder.
    Folder(PathBuf),
}

/// An empty `--depth` value.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("--depth needs a value: stereo, velodyne, none or a folder")]
pub struct EmptyDepthChoice;

impl FromStr for DepthChoice {
    type Err = EmptyDepthChoice;

    fn from_str(s: &str) -> Result<Self, EmptyDepthChoice> {
        Ok(match s {
            "" => return Err(EmptyDepthChoice),
            "stereo" => DepthChoice::Stereo,
            "velodyne" | "lidar" => DepthChoice::Velodyne,
            "none" => DepthChoice::None,
            dir => DepthChoice::Folder(PathBuf::from(dir)),
        })
    }
}

/// What a pseudo-LiDAR folder holds for a sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FolderKind {
    /// float32 x, y, z, r points in the LiDAR frame (`.bin`).
    Points,
    /// 16-bit depth PNGs of cam2, metres x 256, back-projected.
    DepthPng,
}

/// A pseudo-LiDAR or depth folder, its layout resolved per sequence.
#[derive(Clone, Debug)]
pub struct DepthFolder {
    pub root: PathBuf,
    sequences: HashMap<String, (FrameDir, FolderKind)>,
}

impl DepthFolder {
    /// The file of `frame` of `sequence` and what it holds.
    pub fn file(&self, sequence: &str, frame: u32) -> Option<(PathBuf, FolderKind)> {
        self.sequences
            .get(sequence)
            .map(|(dir, kind)| (dir.path(frame), *kind))
    }

    /// Finds, for each sequence, which layout of SPEC §6 `root` is in:
    /// `ROOT/sequences/SS/NNNNNN.bin` (SGN's `sequences_msnet3d_lidar`),
    /// `ROOT/SEQ/NNNNNN.bin` (KITTI-360 `msnet3d_pseudo_lidar`),
    /// `ROOT/sequences/SS/velodyne/NNNNNN.bin` (`sphere stereo --write points`) or
    /// `ROOT/sequences/SS/depth/NNNNNN.png`. The velodyne layout is refused when `root`
    /// is the dataset itself: that is the LiDAR scan, asked for with `--depth velodyne`.
    pub fn open(
        root: &Path,
        data: &DatasetRoot,
        sequences: &[SequenceFiles],
    ) -> Result<Self, DataError> {
        if !root.is_dir() {
            return Err(DataError::Missing {
                path: root.to_path_buf(),
                message: "no such depth folder (--depth takes stereo, velodyne, none or a folder)"
                    .into(),
            });
        }
        let is_dataset = same_dir(root, &data.root);
        let mut found = HashMap::new();
        for seq in sequences {
            let candidates = [
                (
                    root.join("sequences").join(&seq.name),
                    "bin",
                    FolderKind::Points,
                ),
                (root.join(&seq.name), "bin", FolderKind::Points),
                (
                    root.join("sequences").join(&seq.name).join("velodyne"),
                    "bin",
                    FolderKind::Points,
                ),
                (
                    root.join("sequences").join(&seq.name).join("depth"),
                    "png",
                    FolderKind::DepthPng,
                ),
            ];
            let mut hit = None;
            for (i, (dir, ext, kind)) in candidates.iter().enumerate() {
                if is_dataset && i == 2 {
                    continue;
                }
                let mut d = FrameDir {
                    dir: dir.clone(),
                    ext,
                    digits: seq.images.digits,
                };
                if !d.scan()?.is_empty() {
                    hit = Some((d, *kind));
                    break;
                }
            }
            let Some(hit) = hit else {
                let tried: Vec<String> = candidates
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| !(is_dataset && *i == 2))
                    .map(|(_, (d, ext, _))| format!("{}/*.{ext}", d.display()))
                    .collect();
                let lidar_hint = if is_dataset && candidates[2].0.is_dir() {
                    "; its velodyne/ is the LiDAR scan: use --depth velodyne for a LiDAR-assisted run"
                } else {
                    ""
                };
                return Err(DataError::Missing {
                    path: root.to_path_buf(),
                    message: format!(
                        "no pseudo-LiDAR points or depth maps for sequence {} (looked for {}){lidar_hint}",
                        seq.name,
                        tried.join(", ")
                    ),
                });
            };
            found.insert(seq.name.clone(), hit);
        }
        Ok(Self {
            root: root.to_path_buf(),
            sequences: found,
        })
    }
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// The stereo matcher a stereo source runs.
#[derive(Clone)]
pub struct StereoSetup {
    pub backend: Backend,
    pub config: SgmConfig,
}

/// A depth source, resolved against a dataset.
#[derive(Clone)]
pub enum DepthSource {
    /// No depth: the occupancy prior is empty.
    None,
    /// The dataset's own LiDAR scans.
    Velodyne,
    /// A pseudo-LiDAR or depth folder.
    Folder(DepthFolder),
    /// Semi-global matching of the frame's left and right images.
    Stereo(StereoSetup),
}

impl DepthSource {
    /// Resolves `choice` for `sequences` of `data`. `stereo` gives the matcher when the
    /// choice is (or defaults to) stereo.
    pub fn resolve(
        choice: &DepthChoice,
        data: &DatasetRoot,
        sequences: &[SequenceFiles],
        stereo: impl FnOnce() -> Result<StereoSetup, DataError>,
    ) -> Result<Self, DataError> {
        Ok(match choice {
            DepthChoice::None => DepthSource::None,
            DepthChoice::Velodyne => DepthSource::Velodyne,
            DepthChoice::Folder(dir) => {
                DepthSource::Folder(DepthFolder::open(dir, data, sequences)?)
            }
            DepthChoice::Stereo => DepthSource::Stereo(stereo()?),
            DepthChoice::Default => {
                if let Some(seq) = sequences.iter().find(|s| !s.right.exists()) {
                    return Err(DataError::Missing {
                        path: seq.right.dir.clone(),
                        message: format!(
                            "no right images, so the default depth source (stereo, camera-only) \
                             cannot run for sequence {}. Choose one with --depth: \
                             stereo (needs the right images), \
                             DIR (a pseudo-LiDAR folder: DIR/sequences/SS/NNNNNN.bin, DIR/SEQ/NNNNNN.bin, \
                             DIR/sequences/SS/velodyne/NNNNNN.bin or DIR/sequences/SS/depth/NNNNNN.png), \
                             velodyne (the LiDAR scan; scores are then LiDAR-assisted), \
                             or none (no depth prior)",
                            seq.name
                        ),
                    });
                }
                DepthSource::Stereo(stereo()?)
            }
        })
    }

    /// The file `frame` reads, if this source reads one: the right image, the scan, or
    /// the folder's file.
    pub fn file(&self, seq: &SequenceFiles, frame: u32) -> Option<PathBuf> {
        match self {
            DepthSource::None => None,
            DepthSource::Velodyne => Some(seq.velodyne.path(frame)),
            DepthSource::Folder(f) => f.file(&seq.name, frame).map(|(p, _)| p),
            DepthSource::Stereo(_) => Some(seq.right_image(frame)),
        }
    }

    /// Checks, before any work, that every frame has its depth file; the error names
    /// the first missing one and how many are missing.
    pub fn check_frames(
        &self,
        sequences: &[SequenceFiles],
        frames: &[JobFrame],
    ) -> Result<(), DataError> {
        let mut missing: Vec<PathBuf> = Vec::new();
        for f in frames {
            let Some(seq) = sequences.iter().find(|s| s.name == f.sequence) else {
                continue;
            };
            if let Some(p) = self.file(seq, f.frame) {
                if !p.is_file() {
                    missing.push(p);
                }
            }
        }
        let Some(first) = missing.first() else {
            return Ok(());
        };
        let what = match self {
            DepthSource::Velodyne => "LiDAR scan",
            DepthSource::Folder(_) => "pseudo-LiDAR folder file",
            DepthSource::Stereo(_) => "right image (stereo depth)",
            DepthSource::None => "depth file",
        };
        Err(DataError::Missing {
            path: first.clone(),
            message: format!(
                "missing {what} ({} of {} frames have none)",
                missing.len(),
                frames.len()
            ),
        })
    }

    /// The label every score of the run carries: `stereo`, `pseudo-lidar:DIR`,
    /// `velodyne` or `none`.
    pub fn label(&self) -> String {
        match self {
            DepthSource::None => "none".into(),
            DepthSource::Velodyne => "velodyne".into(),
            DepthSource::Folder(f) => format!("pseudo-lidar:{}", f.root.display()),
            DepthSource::Stereo(_) => "stereo".into(),
        }
    }

    /// Whether the run uses the LiDAR scan.
    pub fn lidar_assisted(&self) -> bool {
        matches!(self, DepthSource::Velodyne)
    }
}

/// How a depth-source label reads in a report: camera-only or LiDAR-assisted.
pub fn describe_label(label: &str) -> String {
    match label {
        "velodyne" => "velodyne (LiDAR-assisted)".into(),
        "none" => "none (camera-only, no depth prior)".into(),
        "stereo" => "stereo (camera-only, built-in SGM)".into(),
        other if other.starts_with("pseudo-lidar:") => {
            format!("{other} (camera-only pseudo-LiDAR)")
        }
        other => other.into(),
    }
}
