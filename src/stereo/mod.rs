//! Built-in stereo depth: semi-global matching of a rectified KITTI pair (image_2 left,
//! image_3 right) on the GPU, disparity to cam2 depth with the focal length and
//! baseline of `calib.txt`, and KITTI's D1 error against a ground-truth depth map.
//!
//! The matcher is a graph of the [`crate::ops::stereo`] stages, so it runs on either backend and its
//! volumes split into row bands under the device's binding limit like any tensor.

use std::collections::hash_map::Entry;
use std::collections::HashMap;

use thiserror::Error;

use crate::backend::Backend;
use crate::data::calib::Calib;
use crate::data::image::{DepthImage, RgbImage};
use crate::graph::profile::Profile;
use crate::graph::{Executor, Graph, GraphError, ValueId};
use crate::ops::image::pack_rgb;
use crate::ops::stereo::{Aggregate, Census, Cost, LrCheck, Median3, Texture, Wta};
use crate::tensor::DType;

/// Semi-global matching settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SgmConfig {
    /// Disparities searched: 0..disparities (pixels at full resolution).
    pub disparities: usize,
    /// Penalty of a one-pixel disparity step along a path (census cost units, 0..62).
    pub p1: u32,
    /// Penalty of a larger step.
    pub p2: u32,
    /// Aggregation directions: 4 or 8.
    pub paths: usize,
    /// Left-right check: the largest disagreement kept, in pixels.
    pub lr_max_diff: f32,
    /// Uniqueness margin in percent: the best path sum must beat every sum two or more
    /// disparities away by this much (0 = off).
    pub uniqueness: u32,
    /// Texture check: the least mean absolute luminance difference (grey levels) of a
    /// pixel to its census window for its disparity to count (0 = off).
    pub min_contrast: u32,
    /// 3x3 median of the checked disparities.
    pub median: bool,
}

impl Default for SgmConfig {
    fn default() -> Self {
        Self {
            disparities: 192,
            p1: 10,
            p2: 120,
            paths: 4,
            lr_max_diff: 1.0,
            uniqueness: 10,
            min_contrast: 3,
            median: true,
        }
    }
}

impl SgmConfig {
    /// For the depth branch's points (`sphere complete --stereo`): 8 paths and strict
    /// uniqueness and texture checks, so that fewer but cleaner points reach the
    /// occupancy prior, where one stray point marks a voxel occupied. On the held-out
    /// synthetic frames it keeps 19 % of the pixels at D1 0.9 % and lifts SC IoU from
    /// 40.8 (the depth-map defaults) to 49.3 (README, Stereo depth).
    pub fn for_points() -> Self {
        Self {
            paths: 8,
            uniqueness: 50,
            min_contrast: 8,
            ..Self::default()
        }
    }
}

/// A stereo failure.
#[derive(Debug, Error)]
pub enum StereoError {
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error("{0}")]
    Input(String),
}

/// A disparity map of the left image in pixels, row-major; negative = invalid.
#[derive(Clone, Debug, PartialEq)]
pub struct Disparity {
    pub width: u32,
    pub height: u32,
    pub values: Vec<f32>,
}

impl Disparity {
    /// Share of pixels with a valid disparity.
    pub fn density(&self) -> f64 {
        self.values.iter().filter(|&&d| d >= 0.0).count() as f64 / self.values.len().max(1) as f64
    }
}

/// The matcher's graph for `width x height` images: inputs left, right (packed RGB
/// `[H, W]` u32); output the disparity `[H, W]` f32.
pub fn sgm_graph(
    width: usize,
    height: usize,
    cfg: &SgmConfig,
) -> Result<(Graph, ValueId, ValueId), GraphError> {
    let mut g = Graph::new();
    let left = g.input("stereo.left", &[height, width], DType::U32);
    let right = g.input("stereo.right", &[height, width], DType::U32);
    let cl = g.add("stereo.census_left", Census, &[left])?;
    let cr = g.add("stereo.census_right", Census, &[right])?;
    let d = cfg.disparities;
    let cost = g.add("stereo.cost", Cost { disparities: d }, &[cl, cr])?;
    let agg = Aggregate {
        disparities: d,
        p1: cfg.p1,
        p2: cfg.p2,
        paths: cfg.paths,
    };
    let sums = g.add("stereo.aggregate", agg, &[cost])?;
    let wta = g.node(
        "stereo.wta",
        Wta {
            disparities: d,
            uniqueness: cfg.uniqueness,
        },
        &[sums],
    )?;
    let max_diff = cfg.lr_max_diff;
    let mut disp = g.add("stereo.lr_check", LrCheck { max_diff }, &[wta[0], wta[1]])?;
    if cfg.min_contrast > 0 {
        let min_contrast = cfg.min_contrast;
        disp = g.add("stereo.texture", Texture { min_contrast }, &[left, disp])?;
    }
    if cfg.median {
        disp = g.add("stereo.median", Median3, &[disp])?;
    }
    g.output(disp);
    Ok((g, left, right))
}

/// Semi-global matching of pairs of one size on a backend.
pub struct StereoMatcher {
    exec: Executor,
    left: ValueId,
    right: ValueId,
    pub width: u32,
    pub height: u32,
    pub config: SgmConfig,
}

impl StereoMatcher {
    pub fn new(
        backend: &Backend,
        width: u32,
        height: u32,
        config: &SgmConfig,
    ) -> Result<Self, GraphError> {
        let (g, left, right) = sgm_graph(width as usize, height as usize, config)?;
        Ok(Self {
            exec: backend.executor(g)?,
            left,
            right,
            width,
            height,
            config: *config,
        })
    }

    /// The left image's disparity (blocking; in the browser await
    /// [`StereoMatcher::run_async`]).
    pub fn run(&mut self, left: &RgbImage, right: &RgbImage) -> Result<Disparity, StereoError> {
        crate::gpu::context::pollster_or_ready(self.run_async(left, right))
    }

    /// [`StereoMatcher::run`] as a future that awaits the readback.
    pub async fn run_async(
        &mut self,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<Disparity, StereoError> {
        for (name, img) in [("left", left), ("right", right)] {
            if (img.width, img.height) != (self.width, self.height) {
                return Err(StereoError::Input(format!(
                    "{name} image is {}x{}, the matcher was built for {}x{}",
                    img.width, img.height, self.width, self.height
                )));
            }
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let l = pack_rgb(w, h, &left.data);
        let r = pack_rgb(w, h, &right.data);
        let out = self
            .exec
            .run_async(&[(self.left, &l), (self.right, &r)])
            .await?;
        Ok(Disparity {
            width: self.width,
            height: self.height,
            values: out[0].as_f32().to_vec(),
        })
    }

    /// Per-stage times of the last run, when measured.
    pub fn profile(&self) -> Option<&Profile> {
        self.exec.profile()
    }

    /// Planned device bytes of the volumes (None on the cpu backend).
    pub fn device_bytes(&self) -> Option<u64> {
        self.exec.memory().map(|m| m.0)
    }
}

/// Matchers of one configuration for every image size met (KITTI sequences differ),
/// each built on first use.
pub struct StereoMatchers {
    backend: Backend,
    config: SgmConfig,
    by_size: HashMap<(u32, u32), StereoMatcher>,
}

impl StereoMatchers {
    pub fn new(backend: &Backend, config: &SgmConfig) -> Self {
        Self {
            backend: backend.clone(),
            config: *config,
            by_size: HashMap::new(),
        }
    }

    /// The left image's disparity, with the matcher for its size.
    pub fn run(&mut self, left: &RgbImage, right: &RgbImage) -> Result<Disparity, StereoError> {
        crate::gpu::context::pollster_or_ready(self.run_async(left, right))
    }

    /// [`StereoMatchers::run`] as a future that awaits the readback.
    pub async fn run_async(
        &mut self,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<Disparity, StereoError> {
        let m = match self.by_size.entry((left.width, left.height)) {
            Entry::Occupied(e) => e.into_mut(),
            Entry::Vacant(e) => e.insert(StereoMatcher::new(
                &self.backend,
                left.width,
                left.height,
                &self.config,
            )?),
        };
        m.run_async(left, right).await
    }
}

/// Focal length and baseline of the rectified cam2 / cam3 pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoGeometry {
    /// fx of P2, pixels.
    pub focal: f64,
    /// cam2 to cam3 distance along x, metres.
    pub baseline: f64,
}

impl StereoGeometry {
    /// From `P2` and `P3` (`P = K [I | t]`, `t_x = (P[0][3] - c_x P[2][3]) / f_x`); the
    /// error does not name the file (callers add `calib.source`).
    pub fn from_calib(calib: &Calib) -> Result<Self, StereoError> {
        let (a, b) = (calib.intrinsics(2), calib.intrinsics(3));
        let tx = |cam: usize| {
            let p = &calib.p[cam];
            (p[0][3] - p[0][2] * p[2][3]) / p[0][0]
        };
        let baseline = tx(2) - tx(3);
        let close = |u: f64, v: f64| (u - v).abs() <= 1e-3 * u.abs().max(1.0);
        if !(close(a.fx, b.fx) && close(a.fy, b.fy) && close(a.cy, b.cy)) {
            return Err(StereoError::Input(format!(
                "P2 and P3 are not a rectified pair (fx {} / {}, cy {} / {})",
                a.fx, b.fx, a.cy, b.cy
            )));
        }
        if baseline.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(StereoError::Input(format!(
                "P3 is not right of P2 (baseline {baseline} m)"
            )));
        }
        Ok(Self {
            focal: a.fx,
            baseline,
        })
    }

    /// Depth in metres of a disparity in pixels.
    pub fn depth(&self, disparity: f32) -> f32 {
        (self.focal * self.baseline / disparity as f64) as f32
    }
}

/// Disparities below this give no depth (beyond ~380 m on KITTI): noise, not range.
pub const MIN_DISPARITY: f32 = 1.0;

/// cam2 depth of a disparity map: `z = f B / d`; invalid or tiny disparities give 0.
pub fn disparity_to_depth(disp: &Disparity, geom: &StereoGeometry) -> DepthImage {
    DepthImage {
        width: disp.width,
        height: disp.height,
        metres: disp
            .values
            .iter()
            .map(|&d| {
                if d >= MIN_DISPARITY {
                    geom.depth(d)
                } else {
                    0.0
                }
            })
            .collect(),
    }
}

/// KITTI's D1 error: a pixel is bad when its disparity is off by more than 3 px and
/// by more than 5 % of the true disparity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct D1 {
    /// Pixels with a ground-truth depth.
    pub ground_truth: usize,
    /// Of those, the ones with a valid estimate.
    pub estimated: usize,
    /// Of those, the bad ones.
    pub bad: usize,
}

impl D1 {
    /// Bad share of the estimated pixels.
    pub fn d1_valid(&self) -> f64 {
        self.bad as f64 / self.estimated.max(1) as f64
    }
    /// Bad share of all ground-truth pixels, counting a missing estimate as bad.
    pub fn d1_all(&self) -> f64 {
        (self.bad + self.ground_truth - self.estimated) as f64 / self.ground_truth.max(1) as f64
    }
    /// Share of ground-truth pixels with an estimate.
    pub fn density(&self) -> f64 {
        self.estimated as f64 / self.ground_truth.max(1) as f64
    }
    pub fn add(&mut self, o: &D1) {
        self.ground_truth += o.ground_truth;
        self.estimated += o.estimated;
        self.bad += o.bad;
    }
}

/// D1 of `disp` against a ground-truth cam2 depth map (0 = none) of the same size.
pub fn d1_error(
    disp: &Disparity,
    truth: &DepthImage,
    geom: &StereoGeometry,
) -> Result<D1, StereoError> {
    if (disp.width, disp.height) != (truth.width, truth.height) {
        return Err(StereoError::Input(format!(
            "disparity is {}x{}, ground-truth depth {}x{}",
            disp.width, disp.height, truth.width, truth.height
        )));
    }
    let fb = (geom.focal * geom.baseline) as f32;
    let mut e = D1::default();
    for (&d, &z) in disp.values.iter().zip(&truth.metres) {
        if z.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            continue;
        }
        e.ground_truth += 1;
        // 0 is "no estimate" in the KITTI disparity format; count it so here too.
        if d <= 0.0 {
            continue;
        }
        e.estimated += 1;
        let t = fb / z;
        let err = (d - t).abs();
        if err > 3.0 && err > 0.05 * t {
            e.bad += 1;
        }
    }
    Ok(e)
}
