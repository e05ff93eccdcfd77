//! Dataset trees as `sphere` reads them (SPEC §6): which layout a root is in, the
//! sequences it holds (by full or short name), and where each frame's files are.
//!
//! - SemanticKITTI: `ROOT/sequences/SS/{image_2, image_3, velodyne, voxels, depth}/`,
//!   `calib.txt`, `poses.txt` (one cam0 -> world pose a line, line i = frame i).
//! - SSCBench-KITTI-360: `ROOT/data_2d_raw/2013_05_28_drive_00SS_sync/{image_00/data_rect,
//!   image_01/data_rect, voxels}/`, pose files with a frame-index column
//!   (`cam0_to_world.txt`, or `poses.txt` of vehicle poses), the KITTI-360 calibration
//!   (`calib.txt` in the drive, `ROOT/calibration/`, or built in), velodyne scans under
//!   `ROOT/data_3d_raw/SEQ/velodyne_points/data/`.
//!
//! Frame files are named by their number in 6 or 10 digits (KITTI-360's own stems have
//! 10, SSCBench's 6); one directory uses one width.
use std::path::{Path, PathBuf};

use crate::data::calib::{Calib, Mat34, Mat4};
use crate::data::kitti360::{self, PoseFrame};
use crate::data::poses::read_poses;
use crate::data::{DataError, Dataset};

/// The directory layout of a dataset root.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `ROOT/sequences/SS/...`: SemanticKITTI (and sphere's own outputs).
    SemanticKitti,
    /// `ROOT/data_2d_raw/SEQ/...`: SSCBench-KITTI-360.
    Kitti360,
}

/// An official split (SPEC §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Split {
    Train,
    Val,
    Test,
}

/// The sequences of an official split, by canonical name: SemanticKITTI train
/// 00-07, 09, 10 / val 08 / test 11-21; SSCBench-KITTI-360 train 00, 02, 03, 04, 05,
/// 07, 10 / val 06 / test 09 (as `2013_05_28_drive_00SS_sync`).
pub fn split_sequences(dataset: Dataset, split: Split) -> Vec<String> {
    match dataset {
        Dataset::SemanticKitti => {
            let numbers: Vec<u32> = match split {
                Split::Train => vec![0, 1, 2, 3, 4, 5, 6, 7, 9, 10],
                Split::Val => vec![8],
                Split::Test => (11..=21).collect(),
            };
            numbers.iter().map(|n| format!("{n:02}")).collect()
        }
        Dataset::Kitti360 => {
            let numbers = match split {
                Split::Train => kitti360::TRAIN,
                Split::Val => kitti360::VAL,
                Split::Test => kitti360::TEST,
            };
            numbers.iter().map(|&n| kitti360::drive_name(n)).collect()
        }
    }
}

/// Rejects sequence names that could leave the directory `root` (`..`, `/`, ...).
pub fn check_sequence_name(name: &str, root: &Path) -> Result<(), DataError> {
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
        Err(DataError::format(
            root,
            format!("sequence name {name:?} is not a plain directory name"),
        ))
    }
}

/// A directory of per-frame files `NNNNNN.EXT` (or 10-digit stems).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameDir {
    pub dir: PathBuf,
    pub ext: &'static str,
    /// Digits of the stems: 6 or 10.
    pub digits: usize,
}

impl FrameDir {
    /// The file of frame `frame`.
    pub fn path(&self, frame: u32) -> PathBuf {
        self.dir
            .join(format!("{frame:0width$}.{}", self.ext, width = self.digits))
    }

    /// Whether the directory exists.
    pub fn exists(&self) -> bool {
        self.dir.is_dir()
    }

    /// The sorted frame numbers of the directory's `.EXT` files whose stems are all
    /// digits; sets [`Self::digits`] from them. Stems of a width other than 6 or 10, or
    /// of both widths in one directory, are an error naming the files. A missing
    /// directory lists no frames.
    pub fn scan(&mut self) -> Result<Vec<u32>, DataError> {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return Ok(Vec::new());
        };
        let mut frames = Vec::new();
        let mut first: Option<(usize, String)> = None;
        for entry in entries {
            let path = entry.map_err(|e| DataError::io(&self.dir, e))?.path();
            if path.extension().is_none_or(|e| e != self.ext) {
                continue;
            }
            let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
                continue;
            };
            if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
                continue;
            }
            let name = format!("{stem}.{}", self.ext);
            if stem.len() != 6 && stem.len() != 10 {
                return Err(DataError::format(
                    &self.dir,
                    format!("{name}: frame names must have 6 or 10 digits"),
                ));
            }
            match &first {
                None => first = Some((stem.len(), name.clone())),
                Some((len, other)) if *len != stem.len() => {
                    return Err(DataError::format(
                        &self.dir,
                        format!(
                        "mixed frame-name widths: {other} ({len} digits) and {name} ({} digits); \
                             one directory must use one width",
                        stem.len()
                    ),
                    ))
                }
                Some(_) => {}
            }
            let n: u32 = stem.parse().map_err(|_| {
                DataError::format(&self.dir, format!("{name}: frame number out of range"))
            })?;
            frames.push(n);
        }
        if let Some((len, _)) = first {
            self.digits = len;
        }
        frames.sort_unstable();
        Ok(frames)
    }
}

/// A dataset root and its layout.
#[derive(Clone, Debug)]
pub struct DatasetRoot {
    pub root: PathBuf,
    pub layout: Layout,
    /// The label map and class count (from `--dataset`, else from the layout).
    pub dataset: Dataset,
}

impl DatasetRoot {
    /// Opens `root`, telling its layout from `data_2d_raw/` (KITTI-360) or `sequences/`
    /// (SemanticKITTI). `dataset` defaults to the layout's.
    pub fn open(root: &Path, dataset: Option<Dataset>) -> Result<Self, DataError> {
        let layout = if root.join("data_2d_raw").is_dir() {
            Layout::Kitti360
        } else if root.join("sequences").is_dir() {
            Layout::SemanticKitti
        } else if !root.is_dir() {
            return Err(DataError::Missing {
                path: root.to_path_buf(),
                message: "no such dataset directory".into(),
            });
        } else {
            return Err(DataError::format(
                root,
                "a dataset root in neither layout: expected ROOT/sequences/SS/ (SemanticKITTI) \
                 or ROOT/data_2d_raw/2013_05_28_drive_00SS_sync/ (SSCBench-KITTI-360)",
            ));
        };
        let dataset = dataset.unwrap_or(match layout {
            Layout::SemanticKitti => Dataset::SemanticKitti,
            Layout::Kitti360 => Dataset::Kitti360,
        });
        Ok(Self {
            root: root.to_path_buf(),
            layout,
            dataset,
        })
    }

    /// The directory holding the sequence directories.
    pub fn sequences_dir(&self) -> PathBuf {
        match self.layout {
            Layout::SemanticKitti => self.root.join("sequences"),
            Layout::Kitti360 => self.root.join("data_2d_raw"),
        }
    }

    /// The sequence directory names present, sorted.
    pub fn available(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.sequences_dir())
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_dir())
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .collect();
        names.sort();
        names
    }

    /// The directory name of sequence `name`: as given when that directory exists, else
    /// its canonical form (`8` -> `08`; `06`, `6` -> `2013_05_28_drive_0006_sync`).
    /// Unknown names are an error that lists the sequences present.
    pub fn canonical_name(&self, name: &str) -> Result<String, DataError> {
        check_sequence_name(name, &self.root)?;
        let dir = self.sequences_dir();
        if dir.join(name).is_dir() {
            return Ok(name.to_string());
        }
        let candidate = match self.layout {
            Layout::SemanticKitti => name
                .parse::<u32>()
                .ok()
                .filter(|_| name.len() <= 2)
                .map(|n| format!("{n:02}")),
            Layout::Kitti360 => kitti360::drive_number(name).map(kitti360::drive_name),
        };
        match candidate {
            Some(c) if dir.join(&c).is_dir() => Ok(c),
            _ => {
                let have = self.available();
                Err(DataError::Missing {
                    path: dir.join(name),
                    message: format!(
                        "no such sequence (this root has: {})",
                        if have.is_empty() {
                            "none".to_string()
                        } else {
                            have.join(", ")
                        }
                    ),
                })
            }
        }
    }

    /// The files of sequence `name` (any name [`Self::canonical_name`] accepts), with
    /// its image listing (empty for a tree of ground truth alone).
    pub fn sequence(&self, name: &str) -> Result<SequenceFiles, DataError> {
        let name = self.canonical_name(name)?;
        let dir = self.sequences_dir().join(&name);
        let frame_dir = |dir: PathBuf, ext| FrameDir {
            dir,
            ext,
            digits: 6,
        };
        let (images, right, velodyne) = match self.layout {
            Layout::SemanticKitti => (
                frame_dir(dir.join("image_2"), "png"),
                frame_dir(dir.join("image_3"), "png"),
                frame_dir(dir.join("velodyne"), "bin"),
            ),
            Layout::Kitti360 => (
                frame_dir(dir.join("image_00").join("data_rect"), "png"),
                frame_dir(dir.join("image_01").join("data_rect"), "png"),
                frame_dir(
                    self.root
                        .join("data_3d_raw")
                        .join(&name)
                        .join("velodyne_points")
                        .join("data"),
                    "bin",
                ),
            ),
        };
        let mut files = SequenceFiles {
            name,
            layout: self.layout,
            root: self.root.clone(),
            voxels: frame_dir(dir.join("voxels"), "label"),
            dir,
            images,
            right,
            velodyne,
            frames: Vec::new(),
        };
        files.frames = files.images.scan()?;
        // The other frame directories take the image stems' width unless their own
        // files say otherwise.
        for d in [&mut files.right, &mut files.velodyne] {
            d.digits = files.images.digits;
            d.scan()?;
        }
        files.voxels.scan()?;
        Ok(files)
    }
}

/// One sequence's files.
#[derive(Clone, Debug)]
pub struct SequenceFiles {
    /// The sequence's directory name (canonical).
    pub name: String,
    pub layout: Layout,
    /// The sequence directory.
    pub dir: PathBuf,
    /// Left colour images (image_2 / image_00).
    pub images: FrameDir,
    /// Right colour images (image_3 / image_01).
    pub right: FrameDir,
    /// Voxel ground truth (`.label`; the masks sit beside it).
    pub voxels: FrameDir,
    /// The dataset's own LiDAR scans.
    pub velodyne: FrameDir,
    /// The frame numbers of the left images, sorted.
    pub frames: Vec<u32>,
    root: PathBuf,
}

/// A sequence's poses: cam0 -> world by frame number.
#[derive(Clone, Debug)]
pub struct Poses {
    /// The file they came from.
    pub source: PathBuf,
    by_frame: Vec<Option<Mat4>>,
}

impl Poses {
    /// The pose of `frame`, if the file has one.
    pub fn get(&self, frame: u32) -> Option<&Mat4> {
        self.by_frame.get(frame as usize).and_then(Option::as_ref)
    }

    fn from_pairs(source: PathBuf, pairs: Vec<(u32, Mat4)>) -> Self {
        let len = pairs.last().map_or(0, |&(i, _)| i as usize + 1);
        let mut by_frame = vec![None; len];
        for (i, m) in pairs {
            by_frame[i as usize] = Some(m);
        }
        Self { source, by_frame }
    }
}

impl SequenceFiles {
    /// The left image of `frame`.
    pub fn image(&self, frame: u32) -> PathBuf {
        self.images.path(frame)
    }

    /// The right image of `frame`.
    pub fn right_image(&self, frame: u32) -> PathBuf {
        self.right.path(frame)
    }

    /// The voxel file `EXT` (label, invalid, bin, occluded) of `frame`.
    pub fn voxels(&self, frame: u32, ext: &str) -> PathBuf {
        self.voxels.path(frame).with_extension(ext)
    }

    /// The frames with voxel ground truth (`voxels/*.label` or `.bin`) that have an
    /// image, sorted.
    pub fn ground_truth_frames(&self) -> Result<Vec<u32>, DataError> {
        let mut v = self.voxels.clone().scan()?;
        v.extend(
            FrameDir {
                ext: "bin",
                ..self.voxels.clone()
            }
            .scan()?,
        );
        v.sort_unstable();
        v.dedup();
        v.retain(|f| self.frames.binary_search(f).is_ok());
        Ok(v)
    }

    /// The first frame of the sequence on disk: offsets before it are skipped (SPEC §4.2).
    pub fn first_frame(&self) -> u32 {
        self.frames.first().copied().unwrap_or(0)
    }

    /// An error naming the image directory when the sequence has no images.
    pub fn require_images(&self) -> Result<(), DataError> {
        if self.frames.is_empty() {
            Err(DataError::format(&self.images.dir, "no .png images"))
        } else {
            Ok(())
        }
    }

    /// The calibration: `calib.txt` in the sequence directory (KITTI odometry format);
    /// for KITTI-360 without one, `ROOT/calibration/` if it has the KITTI-360 files, else
    /// the built-in SSCBench constants.
    pub fn calib(&self) -> Result<Calib, DataError> {
        let file = self.dir.join("calib.txt");
        let folder = self.root.join("calibration");
        if self.layout == Layout::SemanticKitti || file.exists() {
            Calib::read(&file)
        } else if folder.join(kitti360::CALIBRATION_FILES[0]).exists() {
            kitti360::read_calibration(&folder)
        } else {
            Ok(kitti360::default_calib())
        }
    }

    /// KITTI-360's cam0 -> vehicle pose: `ROOT/calibration/calib_cam_to_pose.txt`
    /// (`image_00`) if present, else the built-in value.
    fn cam_to_pose(&self) -> Result<Mat34, DataError> {
        let file = self.root.join("calibration").join("calib_cam_to_pose.txt");
        if file.exists() {
            kitti360::read_cam_to_pose(&file)
        } else {
            Ok(kitti360::CAM_TO_POSE)
        }
    }

    /// The pose file this sequence uses (whether it exists or not).
    pub fn poses_path(&self) -> PathBuf {
        match self.layout {
            Layout::SemanticKitti => self.dir.join("poses.txt"),
            Layout::Kitti360 => self
                .kitti360_pose_files()
                .into_iter()
                .find(|(p, _)| p.exists())
                .map_or_else(|| self.dir.join("poses.txt"), |(p, _)| p),
        }
    }

    /// KITTI-360 pose files in the order they are looked for: in the drive directory,
    /// then KITTI-360's own `ROOT/data_poses/SEQ/`; cam0 poses before vehicle poses.
    /// `poses.txt` holds vehicle (IMU/GPS) poses as in KITTI-360 and SGN's loader, which
    /// composes them with cam0 -> pose.
    fn kitti360_pose_files(&self) -> Vec<(PathBuf, PoseFrame)> {
        let own = self.root.join("data_poses").join(&self.name);
        let mut v = Vec::new();
        for d in [&self.dir, &own] {
            v.push((d.join("cam0_to_world.txt"), PoseFrame::Cam0));
            v.push((d.join("poses.txt"), PoseFrame::Vehicle));
            // SSCBench's README names its vehicle poses `pose.txt`.
            v.push((d.join("pose.txt"), PoseFrame::Vehicle));
        }
        v
    }

    /// Reads the poses (cam0 -> world). SemanticKITTI: line i is frame i. KITTI-360:
    /// each line starts with its frame index; vehicle poses are turned into cam0 poses
    /// with the calibration's cam0 -> pose.
    pub fn poses(&self) -> Result<Poses, DataError> {
        match self.layout {
            Layout::SemanticKitti => {
                let path = self.poses_path();
                let list = read_poses(&path)?;
                let pairs = list
                    .into_iter()
                    .enumerate()
                    .map(|(i, m)| (i as u32, m))
                    .collect();
                Ok(Poses::from_pairs(path, pairs))
            }
            Layout::Kitti360 => {
                let files = self.kitti360_pose_files();
                let Some((path, frame)) = files.iter().find(|(p, _)| p.exists()) else {
                    return Err(DataError::Missing {
                        path: self.dir.join("poses.txt"),
                        message: format!(
                            "no pose file (looked for {}); past frames need poses",
                            files
                                .iter()
                                .map(|(p, _)| p.display().to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    });
                };
                let pairs = kitti360::read_indexed_poses(path, *frame, &self.cam_to_pose()?)?;
                Ok(Poses::from_pairs(path.clone(), pairs))
            }
        }
    }
}
