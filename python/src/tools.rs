//! The official metrics, the stereo matcher, pictures and the demo data.

use std::path::PathBuf;

use numpy::ndarray::Array;
use numpy::IntoPyArray;
use pyo3::prelude::*;

use sphere::data::image::RgbImage;
use sphere::data::voxels::read_completion_target;
use sphere::data::VoxelGrid;
use sphere::eval::{score, ScoreSequences};
use sphere::input::Split;
use sphere::stereo::{disparity_to_depth, SgmConfig, StereoGeometry, StereoMatcher};
use sphere::viewer::frame::{ModelExtras, ViewerFrame};
use sphere::viewer::picture::{draw_picture, style_for, Picture, PictureOptions};
use sphere::viewer::scene::{Mode, Overlays};

use crate::arrays::{arg_error, check_shape, dataset_arg, with_array};
use crate::engine::Prediction;
use crate::inputs::{calib_arg, check_pair, image_arg, read_calib};
use crate::{choice, data_error, open_backend, sphere_error};

/// The official completion metrics of the predictions under `pred_root` against the
/// ground truth under `gt_root`: the dict `sphere eval` writes as scores.json.
#[pyfunction]
#[pyo3(signature = (gt_root, pred_root=None, sequences=None, split=None, dataset=None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    gt_root: PathBuf,
    pred_root: Option<PathBuf>,
    sequences: Option<Vec<String>>,
    split: Option<&str>,
    dataset: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let which = match (sequences, split) {
        (Some(_), Some(_)) => {
            return Err(arg_error("split", "give sequences= or split=, not both"))
        }
        (Some(s), None) => ScoreSequences::Names(s),
        (None, s) => ScoreSequences::Split(choice::<Split>("split", s.unwrap_or("val"))?),
    };
    let dataset = dataset.map(dataset_arg).transpose()?;
    let report = py
        .detach(|| score(&gt_root, pred_root.as_deref(), &which, dataset, |_, _| {}))
        .map_err(|e| match e {
            sphere::eval::EvalError::Data(d) => data_error(d),
            e => sphere_error(e),
        })?;
    py.import("json")?
        .call_method1("loads", (report.to_json(),))
}

/// Depth of the left image from a rectified stereo pair: float32 (H, W) metres, 0
/// where the matcher keeps no disparity. `preset` "depth" gives the dense depth-map
/// settings of `sphere stereo`, "points" the strict ones `sphere complete` turns
/// into points.
#[pyfunction]
#[pyo3(signature = (left, right, calib, preset="depth", backend="auto", adapter=None))]
pub fn stereo<'py>(
    py: Python<'py>,
    left: &Bound<'py, PyAny>,
    right: &Bound<'py, PyAny>,
    calib: &Bound<'py, PyAny>,
    preset: &str,
    backend: &str,
    adapter: Option<String>,
) -> PyResult<Bound<'py, PyAny>> {
    let config = match preset {
        "depth" => SgmConfig::default(),
        "points" => SgmConfig::for_points(),
        other => {
            return Err(arg_error(
                "preset",
                format!("{other:?} is not one of depth, points"),
            ))
        }
    };
    let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
    check_pair(&l, &r)?;
    let calib = read_calib(calib)?;
    let geom = StereoGeometry::from_calib(&calib).map_err(|e| arg_error("calib", e))?;
    let backend = open_backend(py, backend, adapter)?;
    let depth = py
        .detach(|| -> Result<_, sphere::stereo::StereoError> {
            let mut m = StereoMatcher::new(&backend, l.width, l.height, &config)?;
            Ok(disparity_to_depth(&m.run(&l, &r)?, &geom))
        })
        .map_err(sphere_error)?;
    Ok(
        Array::from_shape_vec((depth.height as usize, depth.width as usize), depth.metres)
            .expect("H x W")
            .into_pyarray(py)
            .into_any(),
    )
}

/// A class grid argument: uint8 (256, 256, 32).
fn grid_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<u8>> {
    let [x, y, z] = VoxelGrid::SEMANTIC_KITTI.dims;
    with_array::<u8, _>(obj, name, |shape, data| {
        check_shape(name, shape, &[Some(x), Some(y), Some(z)], "(256, 256, 32)")?;
        Ok(data.to_vec())
    })
}

/// A picture of a result, uint8 (H, W, 3): what `sphere render` draws.
#[pyfunction]
#[pyo3(signature = (prediction=None, *, view="scene", mode="prediction", gt=None, image=None, calib=None, dataset="semantickitti", width=1280, height=720, anchors=false, gaussians=false, sigma=1.0, fov=false, frustum=false, hide=Vec::new(), flat=false, yaw=None, pitch=None, distance=None, top=false, slice_z=4, backend="auto", adapter=None))]
#[allow(clippy::too_many_arguments)]
pub fn render<'py>(
    py: Python<'py>,
    prediction: Option<&Bound<'py, PyAny>>,
    view: &str,
    mode: &str,
    gt: Option<&Bound<'py, PyAny>>,
    image: Option<&Bound<'py, PyAny>>,
    calib: Option<&Bound<'py, PyAny>>,
    dataset: &str,
    width: u32,
    height: u32,
    anchors: bool,
    gaussians: bool,
    sigma: f32,
    fov: bool,
    frustum: bool,
    hide: Vec<String>,
    flat: bool,
    yaw: Option<f32>,
    pitch: Option<f32>,
    distance: Option<f32>,
    top: bool,
    slice_z: usize,
    backend: &str,
    adapter: Option<String>,
) -> PyResult<Bound<'py, PyAny>> {
    let map = dataset_arg(dataset)?.label_map();
    let picture: Picture = choice("view", view)?;
    let mode: Mode = choice("mode", mode)?;
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let mut frame = ViewerFrame {
        sequence: String::new(),
        frame: 0,
        grid,
        pred: None,
        gt: None,
        image: None,
        calib: None,
        extras: ModelExtras::default(),
    };
    if let Some(p) = prediction {
        if let Ok(p) = p.cast::<Prediction>() {
            let p = p.get();
            frame.pred = Some(p.grid_labels.clone());
            frame.extras = p.extras.clone();
            frame.image = p.image.clone();
            frame.calib = Some(p.calib.clone());
        } else if !p.is_none() {
            frame.pred = Some(grid_arg(p, "prediction")?);
        }
    }
    if let Some(g) = gt {
        frame.gt = Some(
            if g.is_instance_of::<pyo3::types::PyString>() || g.hasattr("__fspath__")? {
                let path: PathBuf = g.extract()?;
                read_completion_target(&path, &grid, map).map_err(data_error)?
            } else {
                grid_arg(g, "gt")?
            },
        );
    }
    if let Some(i) = image {
        frame.image = Some(image_arg(i, "image")?);
    }
    if let Some(c) = calib {
        let c = calib_arg(c)?;
        let tr = c.tr().map_err(|e| arg_error("calib", e))?;
        frame.calib = Some((c, tr));
    }
    if frame.pred.is_none() && frame.gt.is_none() {
        return Err(arg_error(
            "prediction",
            "nothing to draw: give a Prediction, a label grid or gt=",
        ));
    }
    let options = PictureOptions {
        picture,
        style: style_for(mode, &hide, fov, map).map_err(|e| arg_error("hide", e))?,
        overlays: Overlays {
            anchors,
            gaussians,
            sigma,
            frustum,
        },
        width,
        height,
        yaw,
        pitch,
        distance,
        top,
        flat,
        slice_z,
    };
    // Only the 3D view needs a device.
    let backend = if picture == Picture::Scene {
        open_backend(py, backend, adapter)?
    } else {
        sphere::backend::Backend::Cpu
    };
    let img: RgbImage = py
        .detach(|| draw_picture(&backend, &frame, map, &options))
        .map_err(|e| match e {
            e @ sphere::viewer::picture::PictureError::Missing(_) => arg_error(view, e),
            e => sphere_error(e),
        })?;
    Ok(
        Array::from_shape_vec((img.height as usize, img.width as usize, 3), img.data)
            .expect("H x W x 3")
            .into_pyarray(py)
            .into_any(),
    )
}

/// Writes the embedded demo sequence (SemanticKITTI layout, sequence "00": 3 frames
/// of left and right images, poses, scans, depth PNGs and frame 0's voxel ground
/// truth) under `root` and returns `root`.
#[pyfunction]
pub fn write_demo(root: PathBuf) -> PyResult<PathBuf> {
    sphere::assets::write_demo_dataset(&root).map_err(data_error)?;
    Ok(root)
}

/// The class names of a dataset's label map, by class index (0 = "empty").
#[pyfunction]
#[pyo3(signature = (dataset="semantickitti"))]
pub fn classes(dataset: &str) -> PyResult<Vec<&'static str>> {
    let map = dataset_arg(dataset)?.label_map();
    Ok((0..map.num_classes() as u8)
        .map(|c| map.class_name(c).unwrap_or("?"))
        .collect())
}

/// The class colours of a dataset's label map (the official palette, RGB), uint8
/// (N, 3) by class index.
#[pyfunction]
#[pyo3(signature = (dataset="semantickitti"))]
pub fn palette<'py>(py: Python<'py>, dataset: &str) -> PyResult<Bound<'py, PyAny>> {
    let map = dataset_arg(dataset)?.label_map();
    let n = map.num_classes();
    let rgb: Vec<u8> = (0..n as u8)
        .flat_map(|c| map.class_rgb(c).unwrap_or([0, 0, 0]))
        .collect();
    Ok(Array::from_shape_vec((n, 3), rgb)
        .expect("N x 3")
        .into_pyarray(py)
        .into_any())
}
