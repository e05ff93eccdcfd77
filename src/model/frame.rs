//! What one frame feeds the network, prepared on the host: the cropped images of the
//! config's frame offsets, their projection matrices `M_t = P2 T_t` (SPEC §4.2) and the
//! occupancy prior from points (SPEC §4.3).

use super::config::{Config, ORIGIN};
use crate::data::calib::{mul4, Calib, Mat4};
use crate::data::image::RgbImage;
use crate::ops::lift::PROJ_STRIDE;
use crate::tensor::HostTensor;

/// One frame's camera view: its image and projection (LiDAR of the current frame ->
/// pixels of this frame).
#[derive(Clone, Debug)]
pub struct View {
    pub image: RgbImage,
    /// `M_t = P2 T_t`, 3x4 row-major, rounded to f32 once from f64.
    pub projection: [f32; 12],
    /// The file the image was read from, if any: the engine encodes each file once
    /// while it stays inside the temporal window of the frames it runs (a sequence's
    /// frames in order reuse their past images' features).
    pub source: Option<std::path::PathBuf>,
}

/// Everything the network reads for one frame.
#[derive(Clone, Debug, Default)]
pub struct FrameInput {
    /// Per config offset (`frames` order): the view, or None when that offset falls
    /// before the sequence start. The current frame (offset 0) must be present.
    pub views: Vec<Option<View>>,
    /// Points in the current LiDAR frame (x, y, z, r), or None for no depth source.
    pub points: Option<Vec<[f32; 4]>>,
}

/// General 4x4 inverse (Gauss-Jordan, partial pivoting), as `numpy.linalg.inv`.
fn invert(m: &Mat4) -> Mat4 {
    let mut a = *m;
    let mut inv = [[0.0f64; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..4 {
        let pivot = (col..4)
            .max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))
            .unwrap_or(col);
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let d = a[col][col];
        for j in 0..4 {
            a[col][j] /= d;
            inv[col][j] /= d;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                for j in 0..4 {
                    a[r][j] -= f * a[col][j];
                    inv[r][j] -= f * inv[col][j];
                }
            }
        }
    }
    inv
}

/// `M_t = P2 T_t` with `T_t = inv(Pose_t) Pose_cur Tr`, or `Tr` alone for the current
/// frame (`poses` None; `poses` = (Pose_t, Pose_cur) otherwise). Computed in f64 and
/// rounded to f32 once (tools/README.md convention 2).
pub fn projection(p2: &[f64; 12], tr: &Mat4, poses: Option<(&Mat4, &Mat4)>) -> [f32; 12] {
    let mut p = [[0.0f64; 4]; 4];
    for r in 0..3 {
        p[r].copy_from_slice(&p2[4 * r..4 * r + 4]);
    }
    let t = match poses {
        None => *tr,
        Some((pose_t, pose_cur)) => mul4(&mul4(&invert(pose_t), pose_cur), tr),
    };
    let m = mul4(&p, &t);
    let mut out = [0.0f32; 12];
    for r in 0..3 {
        for c in 0..4 {
            out[4 * r + c] = m[r][c] as f32;
        }
    }
    out
}

/// [`projection`] for each offset of the config, with `poses[i]` the pose of frame i;
/// None where frame `cur + offset` does not exist.
pub fn projections(
    cfg: &Config,
    p2: &[f64; 12],
    tr: &Mat4,
    poses: &[Mat4],
    cur: usize,
) -> Vec<Option<[f32; 12]>> {
    cfg.frames
        .iter()
        .map(|&off| {
            if off == 0 {
                return Some(projection(p2, tr, None));
            }
            let idx = cur as i64 + off;
            if idx < 0 || idx as usize >= poses.len() || cur >= poses.len() {
                return None;
            }
            Some(projection(
                p2,
                tr,
                Some((&poses[idx as usize], &poses[cur])),
            ))
        })
        .collect()
}

/// P2 of a calib as 12 f64 values.
pub fn p2(calib: &Calib) -> [f64; 12] {
    let mut v = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            v[4 * r + c] = calib.p[2][r][c];
        }
    }
    v
}

/// Occupancy `O [1, X, Y, Z]`: 1 where a point falls, voxel = floor((p - origin) / vs)
/// per axis in f32; points outside the grid are dropped.
pub fn occupancy(cfg: &Config, points: &[[f32; 4]]) -> HostTensor {
    let [x_n, y_n, z_n] = cfg.feature_grid;
    let vs = cfg.feature_voxel_size();
    let mut occ = vec![0.0f32; x_n * y_n * z_n];
    for p in points {
        let c = [0, 1, 2].map(|k| ((p[k] - ORIGIN[k]) / vs).floor());
        if c.iter()
            .zip([x_n, y_n, z_n])
            .all(|(&v, n)| v >= 0.0 && v < n as f32)
        {
            occ[((c[0] as usize) * y_n + c[1] as usize) * z_n + c[2] as usize] = 1.0;
        }
    }
    HostTensor::f32(&[1, x_n, y_n, z_n], occ)
}

/// The projection input of the lifting: `[T, 16]`, 12 matrix values then 1 if present.
pub fn projection_tensor(views: &[Option<View>]) -> HostTensor {
    let mut v = vec![0.0f32; views.len() * PROJ_STRIDE];
    for (t, view) in views.iter().enumerate() {
        if let Some(view) = view {
            v[t * PROJ_STRIDE..t * PROJ_STRIDE + 12].copy_from_slice(&view.projection);
            v[t * PROJ_STRIDE + 12] = 1.0;
        }
    }
    HostTensor::f32(&[views.len(), PROJ_STRIDE], v)
}
