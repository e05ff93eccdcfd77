//! What the 3D views draw, as instances of two meshes (cubes and spheres): the voxels of
//! a class grid in one of four modes, the anchors, the Gaussians as ellipsoids and the
//! camera frustum.

use glam::{Mat3, Vec3};

use super::primitives::{Ellipsoid, Instance};

use crate::data::labelmap::LabelMap;
use crate::data::VoxelGrid;

/// Which labels the voxels show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Mode {
    /// The prediction.
    #[default]
    Prediction,
    /// The ground truth.
    GroundTruth,
    /// Prediction on the left, ground truth to its right (seen from behind the car).
    SideBySide,
    /// False positives, false negatives and wrong classes against the ground truth.
    Error,
}

/// Error-view colours.
pub const FALSE_POSITIVE: [u8; 3] = [230, 40, 40];
pub const FALSE_NEGATIVE: [u8; 3] = [40, 90, 240];
pub const WRONG_CLASS: [u8; 3] = [250, 200, 30];
pub const CORRECT: [u8; 3] = [150, 150, 150];
/// Ignored ground truth (255).
pub const IGNORED: u8 = 255;

/// Options of the voxel layer.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelStyle {
    pub mode: Mode,
    /// Classes not drawn (by class index).
    pub hidden: Vec<bool>,
    /// Dim voxels outside the camera's view (needs a FOV mask).
    pub dim_outside_fov: bool,
    /// Cube edge as a share of the voxel size.
    pub fill: f32,
}

impl Default for VoxelStyle {
    fn default() -> Self {
        Self {
            mode: Mode::Prediction,
            hidden: vec![false; 256],
            dim_outside_fov: false,
            fill: 0.95,
        }
    }
}

/// The labels a mode shows in one voxel and their colour, or None (not drawn).
fn voxel_colour(mode: Mode, pred: u8, gt: u8, map: &LabelMap, hidden: &[bool]) -> Option<[u8; 3]> {
    let shown = |c: u8| c != 0 && c != IGNORED && !hidden.get(c as usize).copied().unwrap_or(false);
    match mode {
        Mode::Prediction => shown(pred).then(|| map.class_rgb(pred)).flatten(),
        Mode::GroundTruth => shown(gt).then(|| map.class_rgb(gt)).flatten(),
        Mode::SideBySide => unreachable!("side by side draws two grids"),
        Mode::Error => {
            if gt == IGNORED {
                return None;
            }
            // A class hidden in the legend hides its voxels in either role.
            let hid = |c: u8| c != 0 && hidden.get(c as usize).copied().unwrap_or(false);
            if hid(pred) || hid(gt) {
                return None;
            }
            match (pred != 0, gt != 0) {
                (false, false) => None,
                (true, false) => Some(FALSE_POSITIVE),
                (false, true) => Some(FALSE_NEGATIVE),
                (true, true) if pred != gt => Some(WRONG_CLASS),
                (true, true) => Some(CORRECT),
            }
        }
    }
}

/// The voxel cubes of a scene. `pred` and `gt` are class grids of `grid.dims`
/// (`(x * Y + y) * Z + z`); `fov` (same layout, any resolution that divides the grid)
/// marks voxels inside the camera view.
pub fn voxel_instances(
    grid: &VoxelGrid,
    pred: Option<&[u8]>,
    gt: Option<&[u8]>,
    fov: Option<(&[u8], [usize; 3])>,
    map: &LabelMap,
    style: &VoxelStyle,
) -> Vec<Instance> {
    let [nx, ny, nz] = grid.dims;
    let vs = grid.voxel_size;
    let half = Vec3::splat(0.5 * vs * style.fill);
    let origin = Vec3::from_array(grid.origin);
    let mut out = Vec::new();
    let mut layer = |labels: &[u8], other: Option<&[u8]>, mode: Mode, shift: Vec3| {
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let i = (x * ny + y) * nz + z;
                    let (p, g) = match mode {
                        Mode::Error => (labels[i], other.map_or(0, |o| o[i])),
                        Mode::GroundTruth => (0, labels[i]),
                        _ => (labels[i], 0),
                    };
                    let Some(rgb) = voxel_colour(mode, p, g, map, &style.hidden) else {
                        continue;
                    };
                    let inside = match fov {
                        Some((mask, d)) if style.dim_outside_fov => {
                            let (fx, fy, fz) = (nx / d[0], ny / d[1], nz / d[2]);
                            mask[((x / fx) * d[1] + y / fy) * d[2] + z / fz] != 0
                        }
                        _ => true,
                    };
                    let rgb = if inside {
                        rgb
                    } else {
                        rgb.map(|c| (c as u32 * 2 / 7) as u8)
                    };
                    let c = origin
                        + shift
                        + Vec3::new(x as f32 + 0.5, y as f32 + 0.5, z as f32 + 0.5) * vs;
                    out.push(Instance::cuboid(c, half, rgb, 1.0));
                }
            }
        }
    };
    match style.mode {
        Mode::Prediction => {
            if let Some(p) = pred {
                layer(p, None, Mode::Prediction, Vec3::ZERO);
            }
        }
        Mode::GroundTruth => {
            if let Some(g) = gt {
                layer(g, None, Mode::GroundTruth, Vec3::ZERO);
            }
        }
        Mode::Error => {
            if let (Some(p), Some(g)) = (pred, gt) {
                layer(p, Some(g), Mode::Error, Vec3::ZERO);
            }
        }
        Mode::SideBySide => {
            // Ground truth to the right (-y) of the prediction, one grid width and a gap.
            if let Some(p) = pred {
                layer(p, None, Mode::Prediction, Vec3::ZERO);
            }
            if let Some(g) = gt {
                let shift = Vec3::new(0.0, -(ny as f32 * vs) * 1.08, 0.0);
                layer(g, None, Mode::GroundTruth, shift);
            }
        }
    }
    out
}

/// Voxels per class of a grid (index = class), ignoring 255.
pub fn class_counts(labels: &[u8], classes: usize) -> Vec<usize> {
    let mut c = vec![0; classes];
    for &l in labels {
        if (l as usize) < classes {
            c[l as usize] += 1;
        }
    }
    c
}

/// Anchors as small cubes coloured by similarity score, blue (lowest) to red (highest),
/// at feature-voxel centres (`feature` grid).
pub fn anchor_instances(feature: &VoxelGrid, anchors: &[u32], scores: &[f32]) -> Vec<Instance> {
    let [_, ny, nz] = feature.dims;
    let (lo, hi) = scores
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &s| {
            (a.min(s), b.max(s))
        });
    let span = (hi - lo).max(1e-12);
    let origin = Vec3::from_array(feature.origin);
    let half = Vec3::splat(0.3 * feature.voxel_size);
    anchors
        .iter()
        .enumerate()
        .map(|(k, &a)| {
            let a = a as usize;
            let (x, y, z) = (a / (ny * nz), (a / nz) % ny, a % nz);
            let t = scores.get(k).map_or(1.0, |s| (s - lo) / span);
            let rgb = [(255.0 * t) as u8, 60, (255.0 * (1.0 - t)) as u8];
            let c = origin
                + Vec3::new(x as f32 + 0.5, y as f32 + 0.5, z as f32 + 0.5) * feature.voxel_size;
            Instance::cuboid(c, half, rgb, 1.0)
        })
        .collect()
}

/// Colour of Gaussians whose semantics say "empty" (class 0).
pub const EMPTY_GAUSSIAN: [u8; 3] = [175, 175, 185];

/// Gaussians as ellipsoids of `k_sigma` standard deviations (unit sphere mesh scaled),
/// coloured by class (light grey for the empty class), alpha from opacity. Gaussians
/// of `hidden` classes are left out, as their voxels are.
pub fn ellipsoid_instances(
    gaussians: &[Ellipsoid],
    k_sigma: f32,
    map: &LabelMap,
    hidden: &[bool],
) -> Vec<Instance> {
    gaussians
        .iter()
        .filter(|g| g.class == 0 || !hidden.get(g.class as usize).copied().unwrap_or(false))
        .map(|g| {
            let axes = Mat3::from_quat(g.rotation) * Mat3::from_diagonal(g.sigma * k_sigma);
            let rgb = if g.class == 0 {
                EMPTY_GAUSSIAN
            } else {
                map.class_rgb(g.class).unwrap_or(EMPTY_GAUSSIAN)
            };
            Instance::new(g.mean, axes, rgb, g.opacity.clamp(0.05, 1.0))
        })
        .collect()
}

/// The camera frustum (cam2, LiDAR frame) as thin boxes along its 8 edges, out to
/// `depth` metres: `corners` are the image corners' rays' end points and `apex` the
/// camera centre.
pub fn frustum_instances(apex: Vec3, corners: [Vec3; 4], rgb: [u8; 3]) -> Vec<Instance> {
    let mut out = Vec::new();
    let mut edge = |a: Vec3, b: Vec3| {
        let d = b - a;
        let len = d.length();
        if len < 1e-6 {
            return;
        }
        let u = d / len;
        // Any two axes perpendicular to the edge, thin.
        let v = if u.z.abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let w = u.cross(v).normalize();
        let v = w.cross(u);
        let t = 0.06;
        out.push(Instance::new(
            (a + b) * 0.5,
            Mat3::from_cols(u * (len / 2.0), v * t, w * t),
            rgb,
            1.0,
        ));
    };
    for i in 0..4 {
        edge(apex, corners[i]);
        edge(corners[i], corners[(i + 1) % 4]);
    }
    out
}

/// Everything the 3D view shows besides the voxel style.
#[derive(Clone, Debug, PartialEq)]
pub struct Overlays {
    pub anchors: bool,
    pub gaussians: bool,
    /// Ellipsoid size in standard deviations (1 or 3).
    pub sigma: f32,
    pub frustum: bool,
}

impl Default for Overlays {
    fn default() -> Self {
        Self {
            anchors: false,
            gaussians: false,
            sigma: 1.0,
            frustum: false,
        }
    }
}
