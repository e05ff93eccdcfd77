//! Reading one frame of a KITTI-layout sequence into the network's input: the images of
//! the config's frame offsets, their projections, and the depth source (points .bin or
//! a depth PNG back-projected into the LiDAR frame).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::job::JobFrame;
use crate::backend::Backend;
use crate::data::calib::{invert_rigid, Calib, Mat4};
use crate::data::image::{read_depth_png, read_rgb, RgbImage};
use crate::data::layout::{frame_name, Sequence};
use crate::data::points::read_points;
use crate::data::poses::read_poses;
use crate::data::DataError;
use crate::model::frame::{p2, projections, FrameInput, View};
use crate::model::Config;
use crate::stereo::{disparity_to_depth, SgmConfig, StereoGeometry, StereoMatchers};

/// Where depth comes from.
#[derive(Clone)]
pub enum DepthSource {
    /// No depth: the occupancy prior is empty.
    None,
    /// `ROOT/sequences/SS/velodyne/NNNNNN.bin` or `ROOT/sequences/SS/depth/NNNNNN.png`,
    /// whichever exists (points first).
    Root(PathBuf),
    /// Semi-global matching of `image_2` and `image_3` of the frame on `backend`.
    Stereo { backend: Backend, config: SgmConfig },
}

struct SequenceGeometry {
    calib: Calib,
    tr: Mat4,
    poses: Vec<Mat4>,
}

/// Loads frames, caching each sequence's calibration and poses.
pub struct FrameLoader {
    root: PathBuf,
    config: Config,
    depth: DepthSource,
    sequences: HashMap<String, Arc<SequenceGeometry>>,
    /// The stereo matchers, once `DepthSource::Stereo` needs them.
    stereo: Option<StereoMatchers>,
}

impl FrameLoader {
    pub fn new(root: &Path, config: &Config, depth: DepthSource) -> Self {
        Self {
            root: root.to_path_buf(),
            config: config.clone(),
            depth,
            sequences: HashMap::new(),
            stereo: None,
        }
    }

    fn geometry(&mut self, name: &str) -> Result<Arc<SequenceGeometry>, DataError> {
        if let Some(g) = self.sequences.get(name) {
            return Ok(g.clone());
        }
        let seq = Sequence::new(&self.root, name);
        let calib = Calib::read(&seq.calib())?;
        let tr = calib.tr()?;
        let poses = if self.config.frames.len() > 1 {
            read_poses(&seq.poses())?
        } else {
            Vec::new()
        };
        let g = Arc::new(SequenceGeometry { calib, tr, poses });
        self.sequences.insert(name.to_string(), g.clone());
        Ok(g)
    }

    /// Reads everything frame `f` needs.
    pub fn load(&mut self, f: &JobFrame) -> Result<FrameInput, DataError> {
        let g = self.geometry(&f.sequence)?;
        let seq = Sequence::new(&self.root, &f.sequence);
        let cur = f.frame as usize;
        if self.config.frames.len() > 1 && cur >= g.poses.len() {
            return Err(DataError::format(
                &seq.poses(),
                format!(
                    "has {} poses, frame {} needs one",
                    g.poses.len(),
                    frame_name(f.frame)
                ),
            ));
        }
        let mats = projections(&self.config, &p2(&g.calib), &g.tr, &g.poses, cur);
        let mut views = Vec::with_capacity(mats.len());
        for (&off, m) in self.config.frames.iter().zip(mats) {
            let view = match m {
                Some(projection) => {
                    let path = seq.image((cur as i64 + off) as u32);
                    if off != 0 && !path.exists() {
                        None
                    } else {
                        Some(View {
                            image: read_rgb(&path)?,
                            projection,
                        })
                    }
                }
                None => None,
            };
            views.push(view);
        }
        let points = match &self.depth {
            DepthSource::None => None,
            DepthSource::Stereo { backend, config } => {
                let current = self.config.frames.iter().position(|&o| o == 0);
                let left = match current.and_then(|i| views[i].as_ref()) {
                    Some(v) => v.image.clone(),
                    None => read_rgb(&seq.image(f.frame))?,
                };
                let matchers = self
                    .stereo
                    .get_or_insert_with(|| StereoMatchers::new(backend, config));
                Some(stereo_points(matchers, &seq, f.frame, &g, &left)?)
            }
            DepthSource::Root(root) => {
                let s = Sequence::new(root, &f.sequence);
                let bin = s.velodyne(f.frame);
                let png = s.depth(f.frame);
                if bin.exists() {
                    Some(read_points(&bin)?.into_iter().collect())
                } else if png.exists() {
                    Some(depth_to_points(&read_depth_png(&png)?, &g.calib, &g.tr))
                } else {
                    None
                }
            }
        };
        Ok(FrameInput { views, points })
    }
}

/// LiDAR-frame points of the frame's stereo depth (image_2 = `left`, image_3).
fn stereo_points(
    matchers: &mut StereoMatchers,
    seq: &Sequence,
    frame: u32,
    g: &SequenceGeometry,
    left: &RgbImage,
) -> Result<Vec<[f32; 4]>, DataError> {
    let right_path = seq.right_image(frame);
    let right = read_rgb(&right_path)?;
    let geom = StereoGeometry::from_calib(&g.calib)
        .map_err(|e| DataError::format(&seq.calib(), e.to_string()))?;
    let disp = matchers
        .run(left, &right)
        .map_err(|e| DataError::format(&right_path, format!("stereo matching: {e}")))?;
    Ok(depth_to_points(
        &disparity_to_depth(&disp, &geom),
        &g.calib,
        &g.tr,
    ))
}

/// Back-projects a cam2 depth map (metres, 0 = none) into LiDAR-frame points:
/// `X2 = ((u - cx) d / fx, (v - cy) d / fy, d)`, cam0 = X2 - t2 with `P2 = K [I | t2]`,
/// LiDAR = inv(Tr) cam0.
pub fn depth_to_points(
    depth: &crate::data::image::DepthImage,
    calib: &Calib,
    tr: &Mat4,
) -> Vec<[f32; 4]> {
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
