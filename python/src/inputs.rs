//! What one frame feeds the engine, from numpy arrays (`Engine.run(images=..., ...)`)
//! or from a dataset on disk through the engine's own loader (`FrameLoader`,
//! `load_frame`).

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::ndarray::Array;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};

use sphere::data::calib::{to_mat4, Calib, Mat4};
use sphere::data::image::{DepthImage, RgbImage, DEPTH_SCALE};
use sphere::data::DataError;
use sphere::input::{
    depth_to_points, open_sequences, DatasetRoot, DepthChoice, DepthSource, JobFrame, StereoSetup,
};
use sphere::model::frame::{p2, projection, FrameInput, View};
use sphere::stereo::{disparity_to_depth, SgmConfig, StereoGeometry, StereoMatchers};

use crate::arrays::{arg_error, check_shape, dataset_arg, matrix34, with_array};
use crate::{data_error, open_backend, sphere_error};

const CALIB_KEYS: [&str; 5] = ["P0", "P1", "P2", "P3", "Tr"];

/// `calib`: a path to a KITTI `calib.txt`, or a dict of 3x4 matrices `P2` and `Tr`
/// (velodyne -> cam0), optionally `P0`, `P1`, `P3` (P3 for stereo).
pub fn calib_arg(obj: &Bound<'_, PyAny>) -> PyResult<Calib> {
    let calib = read_calib(obj)?;
    if calib.tr.is_none() {
        return Err(arg_error(
            "calib",
            format!(
                "{}: no Tr (velodyne -> cam0) matrix; the engine needs it to place the \
                 voxel grid in the camera (add the Tr line of the odometry calib.txt)",
                calib.source.display()
            ),
        ));
    }
    Ok(calib)
}

/// [`calib_arg`] without requiring `Tr` (stereo reads P2 and P3 only).
pub fn read_calib(obj: &Bound<'_, PyAny>) -> PyResult<Calib> {
    Ok(if let Ok(d) = obj.cast::<PyDict>() {
        let mut p = [[[0.0; 4]; 3]; 4];
        let mut tr = None;
        for (k, v) in d.iter() {
            let key: String = k
                .extract()
                .map_err(|_| arg_error("calib", "keys must be strings"))?;
            let name = format!("calib[{key:?}]");
            match key.as_str() {
                "Tr" => tr = Some(matrix34(&v, &name, true)?),
                "P0" | "P1" | "P2" | "P3" => {
                    let i = (key.as_bytes()[1] - b'0') as usize;
                    p[i] = matrix34(&v, &name, false)?;
                }
                _ => {
                    return Err(arg_error(
                        "calib",
                        format!("unknown key {key:?} (the keys are {CALIB_KEYS:?})"),
                    ))
                }
            }
        }
        if !d.contains("P2")? {
            return Err(arg_error(
                "calib",
                "no P2 (the left colour camera's projection)",
            ));
        }
        Calib {
            p,
            tr,
            source: PathBuf::from("calib (dict)"),
        }
    } else if obj.is_instance_of::<PyString>() || obj.hasattr("__fspath__")? {
        let path: PathBuf = obj.extract()?;
        Calib::read(&path).map_err(data_error)?
    } else {
        return Err(arg_error(
            "calib",
            "expected a path to calib.txt or a dict of 3x4 matrices (P2, Tr, optionally P3)",
        ));
    })
}

/// One image argument: uint8 `(H, W, 3)`, copied once into the engine's frame.
pub fn image_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<RgbImage> {
    with_array::<u8, _>(obj, name, |shape, data| {
        check_shape(name, shape, &[None, None, Some(3)], "(H, W, 3)")?;
        Ok(RgbImage {
            width: shape[1] as u32,
            height: shape[0] as u32,
            data: data.to_vec(),
        })
    })
}

/// `points`: float32 `(N, 4)` (x, y, z, reflectance) in the current LiDAR frame.
pub fn points_arg(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f32; 4]>> {
    with_array::<f32, _>(obj, "points", |shape, data| {
        check_shape("points", shape, &[None, Some(4)], "(N, 4)")?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(arg_error(
                "points",
                format!(
                    "point {} has a non-finite value ({}) in column {}",
                    i / 4,
                    data[i],
                    i % 4
                ),
            ));
        }
        Ok(data
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect())
    })
}

/// `depth`: a cam2 depth map, uint16 `(H, W)` in the KITTI depth-PNG scale (metres x
/// 256) or float32 `(H, W)` metres; 0 = no depth.
pub fn depth_arg(obj: &Bound<'_, PyAny>) -> PyResult<DepthImage> {
    let make = |shape: &[usize], metres: Vec<f32>| -> PyResult<DepthImage> {
        check_shape("depth", shape, &[None, None], "(H, W)")?;
        Ok(DepthImage {
            width: shape[1] as u32,
            height: shape[0] as u32,
            metres,
        })
    };
    let dtype: String = obj
        .getattr("dtype")
        .and_then(|d| d.str().map(|s| s.to_string()))
        .unwrap_or_default();
    if dtype == "float32" {
        with_array::<f32, _>(obj, "depth", |shape, data| {
            if let Some(i) = data.iter().position(|v| !v.is_finite() || *v < 0.0) {
                return Err(arg_error(
                    "depth",
                    format!("pixel {i} is {} (depths are metres >= 0)", data[i]),
                ));
            }
            make(shape, data.to_vec())
        })
    } else {
        with_array::<u16, _>(obj, "depth", |shape, data| {
            make(
                shape,
                data.iter().map(|&v| f32::from(v) / DEPTH_SCALE).collect(),
            )
        })
        .map_err(|e| {
            if dtype.is_empty() || dtype == "uint16" {
                e
            } else {
                arg_error(
                    "depth",
                    format!("expected dtype uint16 or float32, got {dtype}"),
                )
            }
        })
    }
}

/// A stereo pair's images must have one size (`right` names the argument).
pub fn check_pair(left: &RgbImage, right: &RgbImage) -> PyResult<()> {
    if (left.width, left.height) != (right.width, right.height) {
        return Err(arg_error(
            "right",
            format!(
                "{}x{} pixels, the left image is {}x{}",
                right.width, right.height, left.width, left.height
            ),
        ));
    }
    Ok(())
}

/// LiDAR-frame points of the stereo depth of `left` and `right` (SPEC §4.3).
pub fn stereo_points(
    matchers: &mut StereoMatchers,
    calib: &Calib,
    tr: &Mat4,
    left: &RgbImage,
    right: &RgbImage,
) -> PyResult<Vec<[f32; 4]>> {
    check_pair(left, right)?;
    let geom = StereoGeometry::from_calib(calib).map_err(|e| arg_error("calib", e))?;
    let disp = matchers.run(left, right).map_err(sphere_error)?;
    Ok(depth_to_points(
        &disparity_to_depth(&disp, &geom),
        calib,
        tr,
    ))
}

/// A frame built from arrays: the views of the config's offsets (`images[i]` at
/// `offsets[i]`, None before the sequence start), their projections from `calib` and
/// `poses`, and no points yet.
pub fn frame_from_arrays(
    offsets: &[i64],
    images: &Bound<'_, PyAny>,
    calib: &Calib,
    poses: Option<&Bound<'_, PyAny>>,
) -> PyResult<(FrameInput, Vec<Option<Mat4>>)> {
    let list: Vec<Bound<'_, PyAny>> = if images.cast::<numpy::PyUntypedArray>().is_ok() {
        vec![images.clone()]
    } else {
        images
            .try_iter()
            .map_err(|_| arg_error("images", "expected a list of uint8 (H, W, 3) arrays"))?
            .collect::<PyResult<_>>()?
    };
    if list.len() != offsets.len() {
        return Err(arg_error(
            "images",
            format!(
                "{} images given; the model reads {} (frame offsets {offsets:?}, current first)",
                list.len(),
                offsets.len()
            ),
        ));
    }
    let poses: Vec<Option<Mat4>> = match poses {
        None => vec![None; list.len()],
        Some(p) => {
            let items: Vec<Bound<'_, PyAny>> = p
                .try_iter()
                .map_err(|_| arg_error("poses", "expected a list of 4x4 matrices"))?
                .collect::<PyResult<_>>()?;
            if items.len() != list.len() {
                return Err(arg_error(
                    "poses",
                    format!("{} poses for {} images", items.len(), list.len()),
                ));
            }
            items
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    if m.is_none() {
                        Ok(None)
                    } else {
                        matrix34(m, &format!("poses[{i}]"), true).map(|m| Some(to_mat4(m)))
                    }
                })
                .collect::<PyResult<_>>()?
        }
    };
    let tr = calib.tr().map_err(|e| arg_error("calib", e))?;
    let p2 = p2(calib);
    let mut views = Vec::with_capacity(list.len());
    for (i, img) in list.iter().enumerate() {
        if img.is_none() {
            if offsets[i] == 0 {
                return Err(arg_error(
                    &format!("images[{i}]"),
                    "the current frame's image (offset 0) is required",
                ));
            }
            views.push(None);
            continue;
        }
        let image = image_arg(img, &format!("images[{i}]"))?;
        let projection = if offsets[i] == 0 {
            projection(&p2, &tr, None)
        } else {
            let cur = offsets.iter().position(|&o| o == 0).unwrap_or(0);
            let (Some(pose), Some(pose_cur)) = (&poses[i], &poses[cur]) else {
                return Err(arg_error(
                    "poses",
                    format!(
                        "images[{i}] is a past frame (offset {}): it needs its pose and the \
                         current frame's (poses[{i}] and poses[{cur}], cam0 -> world as in \
                         poses.txt)",
                        offsets[i]
                    ),
                ));
            };
            projection(&p2, &tr, Some((pose, pose_cur)))
        };
        views.push(Some(View {
            image,
            projection,
            source: None,
        }));
    }
    Ok((
        FrameInput {
            views,
            points: None,
        },
        poses,
    ))
}

fn matrix_array<'py>(py: Python<'py>, rows: &[[f64; 4]]) -> Bound<'py, PyAny> {
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    Array::from_shape_vec((rows.len(), 4), flat)
        .expect("rows of 4")
        .into_pyarray(py)
        .into_any()
}

fn image_array<'py>(py: Python<'py>, img: &RgbImage) -> Bound<'py, PyAny> {
    Array::from_shape_vec(
        (img.height as usize, img.width as usize, 3),
        img.data.clone(),
    )
    .expect("H x W x 3 bytes")
    .into_pyarray(py)
    .into_any()
}

/// The calibration as the dict `calib=` takes.
pub fn calib_dict<'py>(py: Python<'py>, calib: &Calib) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (i, p) in calib.p.iter().enumerate() {
        d.set_item(format!("P{i}"), matrix_array(py, p))?;
    }
    if let Some(tr) = &calib.tr {
        d.set_item("Tr", matrix_array(py, tr))?;
    }
    Ok(d)
}

/// One frame ready for `Engine.run`: read by the engine's loader from a dataset, or
/// built from arrays.
#[pyclass(frozen, module = "sphere")]
pub struct Frame {
    pub(crate) input: FrameInput,
    pub(crate) calib: Calib,
    pub(crate) poses: Vec<Option<Mat4>>,
    /// The sequence (directory name), when read from a dataset.
    #[pyo3(get)]
    sequence: Option<String>,
    /// The frame number, when read from a dataset.
    #[pyo3(get)]
    frame: Option<u32>,
}

#[pymethods]
impl Frame {
    /// The views' images, uint8 (H, W, 3), current first; None before the sequence start.
    #[getter]
    fn images<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let items: Vec<Bound<'py, PyAny>> = self
            .input
            .views
            .iter()
            .map(|v| match v {
                Some(v) => image_array(py, &v.image),
                None => py.None().into_bound(py),
            })
            .collect();
        PyList::new(py, items)
    }

    /// The depth source's points, float32 (N, 4) in the current LiDAR frame, or None.
    #[getter]
    fn points<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.input.points.as_ref().map(|p| {
            let flat: Vec<f32> = p.iter().flatten().copied().collect();
            Array::from_shape_vec((p.len(), 4), flat)
                .expect("rows of 4")
                .into_pyarray(py)
                .into_any()
        })
    }

    /// The calibration: a dict of 3x4 float64 matrices P0..P3 and Tr.
    #[getter]
    fn calib<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        calib_dict(py, &self.calib)
    }

    /// Per view, its frame's pose (4x4 float64, cam0 -> world), or None.
    #[getter]
    fn poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let items: Vec<Bound<'py, PyAny>> = self
            .poses
            .iter()
            .map(|p| match p {
                Some(m) => matrix_array(py, m),
                None => py.None().into_bound(py),
            })
            .collect();
        PyList::new(py, items)
    }

    fn __repr__(&self) -> String {
        let views = self.input.views.iter().filter(|v| v.is_some()).count();
        let points = self
            .input
            .points
            .as_ref()
            .map_or("no points".to_string(), |p| format!("{} points", p.len()));
        match (&self.sequence, self.frame) {
            (Some(s), Some(f)) => {
                format!("Frame(sequence={s:?}, frame={f}, {views} images, {points})")
            }
            _ => format!("Frame({views} images, {points})"),
        }
    }
}

impl Frame {
    pub fn from_parts(input: FrameInput, calib: Calib, poses: Vec<Option<Mat4>>) -> Self {
        Self {
            input,
            calib,
            poses,
            sequence: None,
            frame: None,
        }
    }
}

/// The depth argument of the loader: None = the default (stereo where the right images
/// exist, else an error listing the choices).
fn depth_choice(depth: Option<&str>) -> PyResult<DepthChoice> {
    match depth {
        None => Ok(DepthChoice::Default),
        Some(s) => s.parse().map_err(|e| arg_error("depth", e)),
    }
}

/// Reads frames of a dataset (SemanticKITTI or SSCBench-KITTI-360 layout) exactly as
/// `sphere complete` does: images of the frame offsets, calibration, poses, and the
/// depth source's points.
#[pyclass(module = "sphere")]
pub struct FrameLoader {
    data: DatasetRoot,
    sequences: Vec<sphere::input::SequenceFiles>,
    loader: Mutex<sphere::input::FrameLoader>,
    offsets: Vec<i64>,
}

#[pymethods]
impl FrameLoader {
    #[new]
    #[pyo3(signature = (root, sequences=None, dataset=None, depth=None, frames=None, backend="auto", adapter=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        root: PathBuf,
        sequences: Option<Vec<String>>,
        dataset: Option<&str>,
        depth: Option<&str>,
        frames: Option<Vec<i64>>,
        backend: &str,
        adapter: Option<String>,
    ) -> PyResult<Self> {
        let dataset = dataset.map(dataset_arg).transpose()?;
        let data = DatasetRoot::open(&root, dataset).map_err(data_error)?;
        let names = sequences.unwrap_or_else(|| data.available());
        let sequences = open_sequences(&data, &names).map_err(data_error)?;
        let offsets = frames.unwrap_or_else(|| vec![0]);
        if offsets.first() != Some(&0) || offsets.iter().any(|&o| o > 0) {
            return Err(arg_error(
                "frames",
                format!("{offsets:?}: the offsets start with 0 (the current frame), the rest are negative"),
            ));
        }
        let choice = depth_choice(depth)?;
        let mut stereo_backend = None;
        if matches!(choice, DepthChoice::Default | DepthChoice::Stereo) {
            stereo_backend = Some(open_backend(py, backend, adapter)?);
        }
        let source = DepthSource::resolve(&choice, &data, &sequences, || {
            Ok(StereoSetup {
                backend: stereo_backend.clone().expect("opened for stereo"),
                config: SgmConfig::for_points(),
            })
        })
        .map_err(data_error)?;
        let loader = sphere::input::FrameLoader::with_offsets(&data, &offsets, source);
        Ok(Self {
            data,
            sequences,
            loader: Mutex::new(loader),
            offsets,
        })
    }

    /// The sequences this loader reads (directory names).
    #[getter]
    fn sequences(&self) -> Vec<String> {
        self.sequences.iter().map(|s| s.name.clone()).collect()
    }

    /// The depth source (`stereo`, `velodyne`, `pseudo-lidar:DIR`, `none`).
    #[getter]
    fn depth(&self) -> String {
        self.loader.lock().expect("loader").depth().label()
    }

    /// The dataset's name: `semantickitti` or `kitti360`.
    #[getter]
    fn dataset(&self) -> &'static str {
        self.data.dataset.as_str()
    }

    /// The frames `sphere complete` visits in `sequence`: those with voxel ground
    /// truth, or every image with `all_frames` (or when there is no ground truth).
    #[pyo3(signature = (sequence, all_frames=false))]
    fn frames(&self, sequence: &str, all_frames: bool) -> PyResult<Vec<u32>> {
        let seq = self.find(sequence)?;
        let frames = sphere::input::list_frames(std::slice::from_ref(seq), all_frames)
            .map_err(data_error)?;
        Ok(frames.into_iter().map(|f| f.frame).collect())
    }

    /// Reads one frame (the GIL is released while files are read and stereo runs).
    fn load(&self, py: Python<'_>, sequence: &str, frame: u32) -> PyResult<Frame> {
        let name = self.find(sequence)?.name.clone();
        let job = JobFrame {
            sequence: name.clone(),
            frame,
        };
        let offsets = self.offsets.clone();
        let (input, calib, poses) = py
            .detach(|| -> Result<_, DataError> {
                let mut loader = self.loader.lock().expect("loader");
                let input = loader.load(&job)?;
                let (calib, _, poses) = loader.geometry(&name)?;
                let per_view = input
                    .views
                    .iter()
                    .zip(&offsets)
                    .map(|(v, &off)| {
                        let t = frame as i64 + off;
                        v.as_ref()
                            .and(poses.as_ref())
                            .and_then(|p| p.get(t as u32).copied())
                    })
                    .collect();
                Ok((input, calib, per_view))
            })
            .map_err(data_error)?;
        Ok(Frame {
            input,
            calib,
            poses,
            sequence: Some(name),
            frame: Some(frame),
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "FrameLoader({}, sequences={:?}, depth={:?}, frames={:?})",
            self.data.root.display(),
            self.sequences(),
            self.depth(),
            self.offsets
        )
    }
}

impl FrameLoader {
    fn find(&self, sequence: &str) -> PyResult<&sphere::input::SequenceFiles> {
        let canonical = self
            .data
            .canonical_name(sequence)
            .map_err(|e| arg_error("sequence", e))?;
        self.sequences
            .iter()
            .find(|s| s.name == canonical)
            .ok_or_else(|| {
                arg_error(
                    "sequence",
                    format!(
                        "{sequence:?} is not one of this loader's sequences {:?}",
                        self.sequences()
                    ),
                )
            })
    }
}

/// One frame of a dataset, read as `sphere complete` reads it (a one-off
/// [`FrameLoader`]).
#[pyfunction]
#[pyo3(signature = (root, sequence, frame, dataset=None, depth=None, frames=None, backend="auto", adapter=None))]
#[allow(clippy::too_many_arguments)]
pub fn load_frame(
    py: Python<'_>,
    root: PathBuf,
    sequence: String,
    frame: u32,
    dataset: Option<&str>,
    depth: Option<&str>,
    frames: Option<Vec<i64>>,
    backend: &str,
    adapter: Option<String>,
) -> PyResult<Frame> {
    let loader = FrameLoader::new(
        py,
        root,
        Some(vec![sequence.clone()]),
        dataset,
        depth,
        frames,
        backend,
        adapter,
    )?;
    loader.load(py, &sequence, frame)
}
