//! One frame as the viewer sees it: prediction and ground truth on the 256 x 256 x 32
//! grid, the camera image and calibration, and — when the model ran here — the FOV
//! mask, anchors and Gaussians.

use std::path::PathBuf;

use glam::{Quat, Vec3};

use super::primitives::Ellipsoid;
use crate::data::calib::{Calib, Mat4};
use crate::data::grid::{to_submission_grid, GridMismatch};
use crate::data::image::{read_rgb, RgbImage};
use crate::data::labelmap::LabelMap;
use crate::data::layout::Sequence;
use crate::data::voxels::{read_completion_target, read_voxel_labels};
use crate::data::DataError;
use crate::data::VoxelGrid;
use crate::input::{FrameLoader, JobFrame, SequenceFiles};
use crate::model::config::ORIGIN;
use crate::model::EngineError;
use crate::model::{Engine, Prediction};

/// Where a frame's prediction comes from.
#[derive(Clone, Debug)]
pub enum PredictionSource {
    /// A `.label` file of raw ids, or the output root of `sphere complete`
    /// (`DIR/sequences/SS/predictions/NNNNNN.label`).
    Path(PathBuf),
    /// Run the engine on the frame.
    Model,
    /// No prediction (ground truth only).
    None,
}

/// What the model adds besides labels.
#[derive(Clone, Debug, Default)]
pub struct ModelExtras {
    /// The feature grid (anchors and FOV live there).
    pub feature: Option<VoxelGrid>,
    /// FOV mask on the feature grid.
    pub fov: Vec<u8>,
    /// Anchor flat indices (feature grid) by descending similarity, and their scores.
    pub anchors: Vec<u32>,
    pub anchor_scores: Vec<f32>,
    pub gaussians: Vec<Ellipsoid>,
}

/// A frame ready to draw.
#[derive(Clone, Debug)]
pub struct ViewerFrame {
    pub sequence: String,
    pub frame: u32,
    pub grid: VoxelGrid,
    pub pred: Option<Vec<u8>>,
    pub gt: Option<Vec<u8>>,
    pub image: Option<RgbImage>,
    pub calib: Option<(Calib, Mat4)>,
    pub extras: ModelExtras,
}

/// Why a viewer frame could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{}: {source}", path.display())]
    Grid { path: PathBuf, source: GridMismatch },
    #[error("no model to run")]
    NoModel,
    #[error("sequence {sequence} frame {frame}: neither a prediction nor ground truth ({})", gt.display())]
    NothingToShow {
        sequence: String,
        frame: u32,
        gt: PathBuf,
    },
}

/// Where the viewer's frames come from: one sequence of a dataset, its label map, the
/// prediction source, and the model with its frame loader when the model runs here.
pub struct FrameSource {
    pub files: SequenceFiles,
    pub map: &'static LabelMap,
    pub prediction: PredictionSource,
    model: Option<(Engine, FrameLoader)>,
}

impl FrameSource {
    /// `model` is needed for [`PredictionSource::Model`].
    pub fn new(
        files: SequenceFiles,
        map: &'static LabelMap,
        prediction: PredictionSource,
        model: Option<(Engine, FrameLoader)>,
    ) -> Self {
        Self {
            files,
            map,
            prediction,
            model,
        }
    }

    /// The engine, when the model runs here.
    pub fn engine(&self) -> Option<&Engine> {
        self.model.as_ref().map(|(e, _)| e)
    }

    /// Loads `frame` (the image, calibration and ground truth where present) with its
    /// prediction.
    pub fn load(&mut self, frame: u32) -> Result<ViewerFrame, ViewerError> {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let s = &self.files;
        let seq = s.name.clone();
        let image_path = s.image(frame);
        let image = image_path
            .exists()
            .then(|| read_rgb(&image_path))
            .transpose()?;
        let calib = match s.calib() {
            Ok(c) => c.tr().ok().map(|tr| (c, tr)),
            Err(_) => None,
        };
        let gt_path = s.voxels(frame, "label");
        let gt = gt_path
            .exists()
            .then(|| read_completion_target(&gt_path, &grid, self.map))
            .transpose()?;
        let mut extras = ModelExtras::default();
        let pred = match &self.prediction {
            PredictionSource::None => None,
            PredictionSource::Path(p) => {
                let file = if p.is_dir() {
                    Sequence::new(p, &seq).prediction(frame)
                } else {
                    p.clone()
                };
                let raw = read_voxel_labels(&file, &grid)?;
                Some(self.map.to_classes(&raw, &file)?)
            }
            PredictionSource::Model => {
                let (engine, loader) = self.model.as_mut().ok_or(ViewerError::NoModel)?;
                let input = loader.load(&JobFrame {
                    sequence: seq.clone(),
                    frame,
                })?;
                let p = engine.run(&input)?;
                extras = model_extras(engine, &p);
                Some(
                    to_submission_grid(&p.labels, engine.config.output_grid, grid.dims).map_err(
                        |source| ViewerError::Grid {
                            path: image_path.clone(),
                            source,
                        },
                    )?,
                )
            }
        };
        if pred.is_none() && gt.is_none() {
            return Err(ViewerError::NothingToShow {
                sequence: seq,
                frame,
                gt: gt_path,
            });
        }
        Ok(ViewerFrame {
            sequence: seq,
            frame,
            grid,
            pred,
            gt,
            image,
            calib,
            extras,
        })
    }
}

/// FOV, anchors and Gaussians (in metres) of a prediction.
pub fn model_extras(engine: &Engine, p: &Prediction) -> ModelExtras {
    let cfg = &engine.config;
    let vs = cfg.feature_voxel_size();
    let feature = VoxelGrid {
        dims: cfg.feature_grid,
        voxel_size: vs,
        origin: ORIGIN,
    };
    let origin = Vec3::from_array(ORIGIN);
    let gaussians = p
        .gaussians
        .iter()
        .zip(&p.gaussian_classes)
        .map(|(g, &class)| Ellipsoid {
            mean: origin + Vec3::new(g[0], g[1], g[2]) * vs,
            sigma: Vec3::new(g[3], g[4], g[5]) * vs,
            rotation: Quat::from_xyzw(g[7], g[8], g[9], g[6]).normalize(),
            opacity: g[10],
            class,
        })
        .collect();
    ModelExtras {
        feature: Some(feature),
        fov: p.fov_mask.clone(),
        anchors: p.anchors.clone(),
        anchor_scores: p.anchor_scores.clone(),
        gaussians,
    }
}
