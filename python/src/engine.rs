//! `sphere.Engine` (a model on a backend) and `sphere.Prediction` (one frame's result,
//! numpy arrays that own the engine's buffers: moved, not copied).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use numpy::ndarray::Array;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use sphere::backend::Backend;
use sphere::complete::{load_weights, resolve_config, ModelChoice};
use sphere::data::calib::{Calib, Mat4};
use sphere::data::grid::to_submission_grid;
use sphere::data::image::RgbImage;
use sphere::data::voxels::write_prediction;
use sphere::data::VoxelGrid;
use sphere::model::stages::{stage_index, STAGES};
use sphere::model::{Config, EngineOptions, Precision};
use sphere::stereo::{SgmConfig, StereoMatchers};
use sphere::viewer::frame::ModelExtras;

use crate::arrays::{arg_error, dataset_arg};
use crate::inputs::{calib_arg, depth_arg, frame_from_arrays, image_arg, points_arg, Frame};
use crate::{choice, data_error, open_backend, sphere_error};

/// What the engine needs under one lock: it runs one frame at a time.
struct Inner {
    engine: sphere::model::Engine,
    /// The stereo matcher for `right=` images, built on first use.
    stereo: Option<StereoMatchers>,
}

/// A SPHERE model on a backend, built once (weights checked, graphs planned,
/// weights uploaded); `run` completes one frame.
#[pyclass(frozen, module = "sphere")]
pub struct Engine {
    inner: Mutex<Inner>,
    config: Config,
    backend: Backend,
}

#[pymethods]
impl Engine {
    #[new]
    #[pyo3(signature = (weights=None, config=None, backend="auto", precision="f32", adapter=None, frames=None, anchors=None, gaussians=true, logits=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        weights: Option<PathBuf>,
        config: Option<String>,
        backend: &str,
        precision: &str,
        adapter: Option<String>,
        frames: Option<Vec<i64>>,
        anchors: Option<usize>,
        gaussians: bool,
        logits: bool,
    ) -> PyResult<Self> {
        let precision: Precision = choice("precision", precision)?;
        if let Some(w) = weights.as_ref().filter(|w| !w.is_file()) {
            return Err(pyo3::exceptions::PyFileNotFoundError::new_err(format!(
                "weights: {}: no such file",
                w.display()
            )));
        }
        let backend = open_backend(py, backend, adapter)?;
        let model = ModelChoice {
            weights,
            config,
            frames,
            anchors,
        };
        let options = EngineOptions {
            with_gaussians: gaussians,
            precision,
            keep_logits: logits,
            ..Default::default()
        };
        let (engine, config) = py
            .detach(|| -> Result<_, sphere::complete::JobError> {
                let w = load_weights(model.weights.as_deref())?;
                let cfg = resolve_config(&model, &w)?;
                let engine = sphere::model::Engine::new(&backend, &cfg, &w, options)?;
                Ok((engine, cfg))
            })
            .map_err(sphere_error)?;
        Ok(Self {
            inner: Mutex::new(Inner {
                engine,
                stereo: None,
            }),
            config,
            backend,
        })
    }

    /// The model's config as a dict (SPEC §5 `sphere.config`).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.config.to_json(),))
    }

    /// The temporal frame offsets the model reads, current first (`images` order).
    #[getter]
    fn frames(&self) -> Vec<i64> {
        self.config.frames.clone()
    }

    /// Where the engine runs, e.g. "llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)" or "cpu".
    #[getter]
    fn backend(&self) -> String {
        self.backend.name()
    }

    /// Images encoded since the engine was built (a sequence's frames run in order
    /// reuse the features of past images read from the same file).
    #[getter]
    fn images_encoded(&self) -> u64 {
        self.inner.lock().expect("engine").engine.images_encoded()
    }

    /// Completes one frame: either a `Frame` (from `load_frame` / `FrameLoader`) or
    /// arrays. The GIL is released while the engine runs.
    #[pyo3(signature = (frame=None, *, images=None, calib=None, poses=None, points=None, depth=None, right=None))]
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        py: Python<'_>,
        frame: Option<&Bound<'_, Frame>>,
        images: Option<&Bound<'_, PyAny>>,
        calib: Option<&Bound<'_, PyAny>>,
        poses: Option<&Bound<'_, PyAny>>,
        points: Option<&Bound<'_, PyAny>>,
        depth: Option<&Bound<'_, PyAny>>,
        right: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Prediction> {
        let t0 = Instant::now();
        let (mut input, calib, right) = match (frame, images) {
            (Some(f), None) => {
                if calib.is_some() || poses.is_some() {
                    return Err(arg_error(
                        "frame",
                        "a Frame carries its calib and poses: leave out calib= and poses=",
                    ));
                }
                let f = f.get();
                (f.input.clone(), f.calib.clone(), None)
            }
            (None, Some(images)) => {
                let calib =
                    calib_arg(calib.ok_or_else(|| arg_error("calib", "required with images="))?)?;
                let (input, _) = frame_from_arrays(&self.config.frames, images, &calib, poses)?;
                let right = right.map(|r| image_arg(r, "right")).transpose()?;
                (input, calib, right)
            }
            (Some(_), Some(_)) => {
                return Err(arg_error(
                    "images",
                    "give either a Frame or images=, not both",
                ))
            }
            (None, None) => return Err(arg_error("images", "give a Frame or images=")),
        };
        let given = [points.is_some(), depth.is_some(), right.is_some()];
        if given.iter().filter(|&&g| g).count() > 1 {
            return Err(arg_error(
                "points",
                "give at most one depth source: points=, depth= or right=",
            ));
        }
        if given.iter().any(|&g| g) && frame.is_some() {
            return Err(arg_error(
                "points",
                "a Frame carries its depth source's points: leave out points=, depth= and right=",
            ));
        }
        let tr: Mat4 = calib.tr().map_err(|e| arg_error("calib", e))?;
        if let Some(p) = points {
            input.points = Some(points_arg(p)?);
        }
        if let Some(d) = depth {
            let d = depth_arg(d)?;
            input.points = Some(sphere::input::depth_to_points(&d, &calib, &tr));
        }
        let left = input.views[0].as_ref().map(|v| v.image.clone());
        let backend = self.backend.clone();
        let (pred, profile) = py.detach(|| -> PyResult<_> {
            let mut inner = self.inner.lock().expect("engine");
            if let Some(right) = &right {
                let left = left.as_ref().expect("the current view is checked");
                let matchers = inner
                    .stereo
                    .get_or_insert_with(|| StereoMatchers::new(&backend, &SgmConfig::for_points()));
                input.points = Some(crate::inputs::stereo_points(
                    matchers, &calib, &tr, left, right,
                )?);
            }
            let pred = inner.engine.run(&input).map_err(sphere_error)?;
            let mut stages = vec![0.0f64; STAGES.len()];
            if let Some(p) = inner.engine.profile() {
                for n in &p.nodes {
                    stages[stage_index(&n.name)] += n.seconds;
                }
            }
            let extras = sphere::viewer::frame::model_extras(&inner.engine, &pred);
            Ok((pred, (stages, extras)))
        })?;
        let (stages, extras) = profile;
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let labels = to_submission_grid(&pred.labels, self.config.output_grid, grid.dims)
            .map_err(sphere_error)?;
        let timings = PyDict::new(py);
        for (name, s) in STAGES.iter().zip(&stages) {
            timings.set_item(*name, *s)?;
        }
        timings.set_item("total", t0.elapsed().as_secs_f64())?;
        Prediction::new(
            py,
            &self.config,
            pred,
            labels,
            extras,
            left,
            calib,
            tr,
            timings,
        )
    }

    fn __repr__(&self) -> String {
        format!(
            "Engine(config={:?}, backend={:?})",
            self.config.name,
            self.backend.name()
        )
    }
}

/// One frame's completion.
#[pyclass(frozen, module = "sphere")]
pub struct Prediction {
    /// Class per voxel, uint8 (256, 256, 32) on the SemanticKITTI grid (x forward, y
    /// left, z up; the model's output grid repeated up to it if smaller).
    #[pyo3(get)]
    labels: Py<PyAny>,
    /// `V_SSC`, float32 (N, Xo, Yo, Zo) on the model's output grid, when the engine was
    /// built with `logits=True`; else None.
    #[pyo3(get)]
    logits: Py<PyAny>,
    /// Anchor indices into the feature grid (flat `(x * Y + y) * Z + z`), uint32 (K,),
    /// by descending similarity.
    #[pyo3(get)]
    anchors: Py<PyAny>,
    /// The similarity score of each anchor, float32 (K,).
    #[pyo3(get)]
    anchor_scores: Py<PyAny>,
    /// The Gaussians, in metres in the LiDAR frame: `mean` (K, 3), `scale` (K, 3),
    /// `rotation` (K, 4) w x y z, `opacity` (K,), `class` (K,) uint8.
    #[pyo3(get)]
    gaussians: Py<PyAny>,
    /// 1 where a feature voxel is inside the camera's view, uint8 on the feature grid.
    #[pyo3(get)]
    fov_mask: Py<PyAny>,
    /// Seconds per stage (GPU timestamps where the adapter has them, else host
    /// clock) and `total` (wall clock of `run`).
    #[pyo3(get)]
    timings: Py<PyAny>,
    /// Host copies for `save` and `render`.
    pub(crate) grid_labels: Vec<u8>,
    pub(crate) extras: ModelExtras,
    pub(crate) image: Option<RgbImage>,
    pub(crate) calib: (Calib, Mat4),
}

impl Prediction {
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config: &Config,
        pred: sphere::model::Prediction,
        labels: Vec<u8>,
        extras: ModelExtras,
        image: Option<RgbImage>,
        calib: Calib,
        tr: Mat4,
        timings: Bound<'_, PyDict>,
    ) -> PyResult<Self> {
        let [x, y, z] = VoxelGrid::SEMANTIC_KITTI.dims;
        let labels_np = Array::from_shape_vec((x, y, z), labels.clone())
            .expect("grid size")
            .into_pyarray(py)
            .into_any()
            .unbind();
        let logits = match pred.logits {
            Some(t) => {
                let shape = t.shape.clone();
                let data = match t.data {
                    sphere::tensor::TensorData::F32(v) => v,
                    _ => unreachable!("V_SSC is f32"),
                };
                Array::from_shape_vec(shape, data)
                    .expect("logit shape")
                    .into_pyarray(py)
                    .into_any()
                    .unbind()
            }
            None => py.None(),
        };
        let [fx, fy, fz] = config.feature_grid;
        let fov = Array::from_shape_vec((fx, fy, fz), pred.fov_mask)
            .expect("feature grid")
            .into_pyarray(py)
            .into_any()
            .unbind();
        let k = extras.gaussians.len();
        let g = PyDict::new(py);
        let col = |f: &dyn Fn(&sphere::viewer::primitives::Ellipsoid) -> Vec<f32>, n: usize| {
            let flat: Vec<f32> = extras.gaussians.iter().flat_map(f).collect();
            Array::from_shape_vec((k, n), flat).expect("K rows")
        };
        g.set_item(
            "mean",
            col(&|e| e.mean.to_array().to_vec(), 3).into_pyarray(py),
        )?;
        g.set_item(
            "scale",
            col(&|e| e.sigma.to_array().to_vec(), 3).into_pyarray(py),
        )?;
        // The engine's own quaternion (w, x, y, z), as SPEC §4.4 orders it.
        let rot: Vec<f32> = pred
            .gaussians
            .iter()
            .flat_map(|r| r[6..10].to_vec())
            .collect();
        g.set_item(
            "rotation",
            Array::from_shape_vec((k, 4), rot)
                .expect("K rows")
                .into_pyarray(py),
        )?;
        let opacity: Vec<f32> = extras.gaussians.iter().map(|e| e.opacity).collect();
        g.set_item("opacity", opacity.into_pyarray(py))?;
        g.set_item("class", pred.gaussian_classes.clone().into_pyarray(py))?;
        Ok(Self {
            labels: labels_np,
            logits,
            anchors: pred.anchors.clone().into_pyarray(py).into_any().unbind(),
            anchor_scores: pred
                .anchor_scores
                .clone()
                .into_pyarray(py)
                .into_any()
                .unbind(),
            gaussians: g.into_any().unbind(),
            fov_mask: fov,
            timings: timings.into_any().unbind(),
            grid_labels: labels,
            extras,
            image,
            calib: (calib, tr),
        })
    }
}

#[pymethods]
impl Prediction {
    /// Writes the labels as `sphere complete` does: a SemanticKITTI `.label` file of
    /// uint16 raw ids (through the dataset's `learning_map_inv`), atomically.
    #[pyo3(signature = (path, dataset="semantickitti"))]
    fn save(&self, path: PathBuf, dataset: &str) -> PyResult<()> {
        let dataset = dataset_arg(dataset)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| data_error(sphere::data::DataError::io(dir, e)))?;
        }
        write_prediction(
            &path,
            &VoxelGrid::SEMANTIC_KITTI,
            dataset.label_map(),
            &self.grid_labels,
        )
        .map_err(data_error)
    }

    fn __repr__(&self) -> String {
        let occupied = self.grid_labels.iter().filter(|&&c| c != 0).count();
        format!(
            "Prediction(labels (256, 256, 32), {occupied} occupied voxels, {} Gaussians)",
            self.extras.gaussians.len()
        )
    }
}
