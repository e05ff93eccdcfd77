//! Reading one frame of a dataset into the network's input: the images of the config's
//! frame offsets, their projections (SPEC §4.2), and the depth source's points (§4.3).

use std::collections::HashMap;
use std::sync::Arc;

use super::depth::{DepthSource, FolderKind};
use super::frames::JobFrame;
use super::layout::{DatasetRoot, Poses, SequenceFiles};
use crate::data::calib::{invert_rigid, Calib, Mat4};
use crate::data::image::{read_depth_png, read_rgb, DepthImage, RgbImage};
use crate::data::points::read_points;
use crate::data::DataError;
use crate::model::frame::{p2, projection, FrameInput, View};
use crate::model::Config;
use crate::stereo::{disparity_to_depth, StereoGeometry, StereoMatchers};

/// A sequence's files with its calibration and poses, read once.
struct LoadedSequence {
    files: SequenceFiles,
    calib: Calib,
    tr: Mat4,
    /// Read when the config has past frames.
    poses: Option<Poses>,
}

/// Loads frames, caching each sequence's files, calibration and poses.
pub struct FrameLoader {
    data: DatasetRoot,
    /// The temporal frame offsets to load (the config's `frames`, current first).
    offsets: Vec<i64>,
    depth: DepthSource,
    sequences: HashMap<String, Arc<LoadedSequence>>,
    /// The stereo matchers, once a stereo source needs them.
    stereo: Option<StereoMatchers>,
}

impl FrameLoader {
    pub fn new(data: &DatasetRoot, config: &Config, depth: DepthSource) -> Self {
        Self::with_offsets(data, &config.frames, depth)
    }

    /// A loader of the frames at `offsets` (0 = the current frame; negative = past
    /// frames), without a model config (the Python package's loader).
    pub fn with_offsets(data: &DatasetRoot, offsets: &[i64], depth: DepthSource) -> Self {
        Self {
            data: data.clone(),
            offsets: offsets.to_vec(),
            depth,
            sequences: HashMap::new(),
            stereo: None,
        }
    }

    /// The depth source frames are loaded with.
    pub fn depth(&self) -> &DepthSource {
        &self.depth
    }

    fn sequence(&mut self, name: &str) -> Result<Arc<LoadedSequence>, DataError> {
        if let Some(g) = self.sequences.get(name) {
            return Ok(g.clone());
        }
        let files = self.data.sequence(name)?;
        let calib = files.calib()?;
        let tr = calib.tr()?;
        let poses = if self.offsets.len() > 1 {
            Some(files.poses()?)
        } else {
            None
        };
        let g = Arc::new(LoadedSequence {
            files,
            calib,
            tr,
            poses,
        });
        self.sequences.insert(name.to_string(), g.clone());
        Ok(g)
    }

    /// The calibration and `Tr` of a sequence, and its poses when past frames are
    /// loaded (read once per sequence).
    pub fn geometry(&mut self, sequence: &str) -> Result<(Calib, Mat4, Option<Poses>), DataError> {
        let g = self.sequence(sequence)?;
        Ok((g.calib.clone(), g.tr, g.poses.clone()))
    }

    /// Reads everything frame `f` needs. A past offset before the sequence's first
    /// frame is skipped (SPEC §4.2); any other past frame must have its image and
    /// pose, and the error names the file that lacks one.
    pub fn load(&mut self, f: &JobFrame) -> Result<FrameInput, DataError> {
        let g = self.sequence(&f.sequence)?;
        let seq = &g.files;
        let p2 = p2(&g.calib);
        let mut views = Vec::with_capacity(self.offsets.len());
        for &off in &self.offsets {
            let view = if off == 0 {
                let path = seq.image(f.frame);
                Some(View {
                    image: read_rgb(&path)?,
                    projection: projection(&p2, &g.tr, None),
                    source: Some(path),
                })
            } else {
                let t = f.frame as i64 + off;
                if t < seq.first_frame() as i64 {
                    None
                } else {
                    let t = t as u32;
                    let poses = g.poses.as_ref().expect("poses are read for past frames");
                    let pose = |frame: u32| {
                        poses.get(frame).ok_or_else(|| DataError::Missing {
                            path: poses.source.clone(),
                            message: format!(
                                "no pose for frame {frame} (frame {} of sequence {} reads frame {t} at offset {off})",
                                f.frame, seq.name
                            ),
                        })
                    };
                    let path = seq.image(t);
                    if !path.is_file() {
                        return Err(DataError::Missing {
                            path,
                            message: format!(
                                "missing past image (frame {} of sequence {} reads it at offset {off})",
                                f.frame, seq.name
                            ),
                        });
                    }
                    Some(View {
                        image: read_rgb(&path)?,
                        projection: projection(&p2, &g.tr, Some((pose(t)?, pose(f.frame)?))),
                        source: Some(path),
                    })
                }
            };
            views.push(view);
        }
        let points = match &self.depth {
            DepthSource::None => None,
            DepthSource::Velodyne => Some(read_points(&seq.velodyne.path(f.frame))?),
            DepthSource::Folder(folder) => {
                let (path, kind) =
                    folder
                        .file(&seq.name, f.frame)
                        .ok_or_else(|| DataError::Missing {
                            path: folder.root.clone(),
                            message: format!("no files for sequence {}", seq.name),
                        })?;
                Some(match kind {
                    FolderKind::Points => read_points(&path)?,
                    FolderKind::DepthPng => {
                        depth_to_points(&read_depth_png(&path)?, &g.calib, &g.tr)
                    }
                })
            }
            DepthSource::Stereo(setup) => {
                let left = match views[0].as_ref() {
                    Some(v) => v.image.clone(),
                    None => read_rgb(&seq.image(f.frame))?,
                };
                let matchers = self
                    .stereo
                    .get_or_insert_with(|| StereoMatchers::new(&setup.backend, &setup.config));
                Some(stereo_points(
                    matchers, seq, f.frame, &g.calib, &g.tr, &left,
                )?)
            }
        };
        Ok(FrameInput { views, points })
    }
}

/// LiDAR-frame points of the frame's stereo depth (`left`, and the right image).
pub fn stereo_points(
    matchers: &mut StereoMatchers,
    seq: &SequenceFiles,
    frame: u32,
    calib: &Calib,
    tr: &Mat4,
    left: &RgbImage,
) -> Result<Vec<[f32; 4]>, DataError> {
    let right_path = seq.right_image(frame);
    let right = read_rgb(&right_path)?;
    let geom = StereoGeometry::from_calib(calib)
        .map_err(|e| DataError::format(&calib.source, e.to_string()))?;
    let disp = matchers
        .run(left, &right)
        .map_err(|e| DataError::format(&right_path, format!("stereo matching: {e}")))?;
    Ok(depth_to_points(
        &disparity_to_depth(&disp, &geom),
        calib,
        tr,
    ))
}

/// Back-projects a cam2 depth map (metres, 0 = none) into LiDAR-frame points:
/// `X2 = ((u - cx) d / fx, (v - cy) d / fy, d)`, cam0 = X2 - t2 with `P2 = K [I | t2]`,
/// LiDAR = inv(Tr) cam0.
pub fn depth_to_points(depth: &DepthImage, calib: &Calib, tr: &Mat4) -> Vec<[f32; 4]> {
    let p = calib.p[2];
    let (fx, fy, cx, cy) = (p[0][0], p[1][1], p[0][2], p[1][2]);
    let tz = p[2][3];
    let t2 = [(p[0][3] - cx * tz) / fx, (p[1][3] - cy * tz) / fy, tz];
    let inv = invert_rigid(&[tr[0], tr[1], tr[2]]);
    let mut out = Vec::new();
    for v in 0..depth.height as usize {
        for u in 0..depth.width as usize {
            let d = depth.metres[v * depth.width as usize + u] as f64;
            if d <= 0.0 || !d.is_finite() {
                continue;
            }
            let c0 = [
                (u as f64 - cx) * d / fx - t2[0],
                (v as f64 - cy) * d / fy - t2[1],
                d - t2[2],
            ];
            let mut q = [0.0f32; 4];
            for r in 0..3 {
                q[r] =
                    (inv[r][0] * c0[0] + inv[r][1] * c0[1] + inv[r][2] * c0[2] + inv[r][3]) as f32;
            }
            out.push(q);
        }
    }
    out
}
