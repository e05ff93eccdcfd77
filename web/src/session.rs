//! The page's compute: the embedded model and the stereo matcher on the page's device,
//! and one frame's input from the embedded demo files or from files the user dropped.
//! Nothing here touches the filesystem or blocks, so it runs in the browser as it
//! runs natively (where the tests drive it with pollster).

use std::path::{Path, PathBuf};

use sphere::backend::Backend;
use sphere::data::calib::Calib;
use sphere::data::grid::to_submission_grid;
use sphere::data::image::{decode_rgb, RgbImage};
use sphere::data::points::parse_points;
use sphere::data::voxels::{parse_mask, parse_voxel_labels, voxel_label_bytes};
use sphere::data::{DataError, VoxelGrid, SEMANTIC_KITTI};
use sphere::eval::{ConfusionMatrix, Report};
use sphere::input::depth_to_points;
use sphere::model::frame::{p2, projection, FrameInput, View};
use sphere::model::stages::{stage_index, STAGES};
use sphere::model::{Config, Engine, EngineOptions, Weights};
use sphere::stereo::{disparity_to_depth, SgmConfig, StereoGeometry, StereoMatchers};
use sphere::viewer::frame::{model_extras, ViewerFrame};

/// One frame's files: the left image and calibration, and optionally the right image
/// (stereo depth), a points `.bin` (used instead of stereo) and voxel ground truth.
#[derive(Clone)]
pub struct FrameFiles {
    pub name: String,
    pub left: RgbImage,
    pub calib: Calib,
    pub right: Option<RgbImage>,
    pub points: Option<Vec<[f32; 4]>>,
    /// Ground-truth classes (255 = ignored) and the invalid mask, 256 x 256 x 32.
    pub gt: Option<(Vec<u8>, Vec<bool>)>,
}

/// Why a frame could not be completed.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Engine(#[from] sphere::model::EngineError),
    #[error("{0}")]
    Other(String),
}

fn demo(rel: &str) -> Result<&'static [u8], SessionError> {
    sphere::assets::demo_file(rel)
        .ok_or_else(|| SessionError::Other(format!("the page has no demo file {rel}")))
}

/// Frame `frame` (0, 1 or 2) of the embedded demo sequence: both images, the
/// calibration, and frame 0's ground truth.
pub fn demo_frame(frame: u32) -> Result<FrameFiles, SessionError> {
    let seq = format!("sequences/{}", sphere::assets::DEMO_SEQUENCE);
    let name = |dir: &str, ext: &str| format!("{seq}/{dir}/{frame:06}.{ext}");
    let png = |rel: String| -> Result<RgbImage, SessionError> {
        Ok(decode_rgb(demo(&rel)?, Path::new(&rel))?)
    };
    let calib_rel = format!("{seq}/calib.txt");
    let calib_text = String::from_utf8_lossy(demo(&calib_rel)?).into_owned();
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let gt = match sphere::assets::demo_file(&name("voxels", "label")) {
        None => None,
        Some(label) => {
            let path = PathBuf::from(name("voxels", "label"));
            let raw = parse_voxel_labels(label, &path, &grid)?;
            let classes = SEMANTIC_KITTI.to_completion_classes(&raw, &path)?;
            let invalid_rel = name("voxels", "invalid");
            let invalid = parse_mask(demo(&invalid_rel)?, Path::new(&invalid_rel), &grid)?;
            Some((classes, invalid))
        }
    };
    Ok(FrameFiles {
        name: format!("demo frame {frame}"),
        left: png(name("image_2", "png"))?,
        right: Some(png(name("image_3", "png"))?),
        calib: Calib::parse(&calib_text, Path::new(&calib_rel))?,
        points: None,
        gt,
    })
}

/// A frame from dropped files: `*.png` (the one named `image_3` or `right` is the
/// right image, the other the left), `calib.txt`, and optionally a points `.bin`.
pub fn dropped_frame(files: &[(String, Vec<u8>)]) -> Result<FrameFiles, SessionError> {
    let mut left = None;
    let mut right = None;
    let mut calib = None;
    let mut points = None;
    for (name, bytes) in files {
        let lower = name.to_lowercase();
        let path = Path::new(name);
        if lower.ends_with(".png") {
            let img = decode_rgb(bytes, path)?;
            if lower.contains("image_3") || lower.contains("right") {
                right = Some(img);
            } else {
                left = Some(img);
            }
        } else if lower.ends_with(".txt") {
            calib = Some(Calib::parse(&String::from_utf8_lossy(bytes), path)?);
        } else if lower.ends_with(".bin") {
            points = Some(parse_points(bytes, path)?);
        } else {
            return Err(SessionError::Other(format!(
                "{name}: not a frame file (expected image_2 / image_3 PNGs, calib.txt and \
                 optionally a velodyne .bin)"
            )));
        }
    }
    let left = left.ok_or_else(|| {
        SessionError::Other("no left image (an image_2 PNG) among the dropped files".into())
    })?;
    let calib =
        calib.ok_or_else(|| SessionError::Other("no calib.txt among the dropped files".into()))?;
    calib.tr()?;
    Ok(FrameFiles {
        name: "dropped frame".into(),
        left,
        calib,
        right,
        points,
        gt: None,
    })
}

/// What a completed frame gives the page.
pub struct Completed {
    pub name: String,
    /// What the viewer draws: the classes on the 256 x 256 x 32 grid, the ground truth,
    /// the left image and calibration, and the model's FOV, anchors and Gaussians.
    pub view: ViewerFrame,
    /// The submission file's bytes (uint16 raw ids), as `sphere complete` writes them.
    pub label_file: Vec<u8>,
    pub report: Option<Report>,
    /// Device seconds per stage (GPU timestamps when the adapter has them).
    pub stages: Vec<(&'static str, f64)>,
    /// The depth source used.
    pub depth: &'static str,
}

/// The embedded model and the stereo matcher on one backend.
pub struct Session {
    backend: Backend,
    engine: Engine,
    stereo: StereoMatchers,
    pub config: Config,
}

impl Session {
    /// The embedded `small` model in f32 (the browser has no shader-f16).
    pub fn new(backend: &Backend) -> Result<Self, SessionError> {
        let bytes = sphere::assets::DEFAULT_MODEL
            .ok_or_else(|| SessionError::Other("this build has no embedded model".into()))?;
        let weights = Weights::from_bytes(bytes, "embedded model")
            .map_err(|e| SessionError::Other(e.to_string()))?;
        let config = weights
            .config
            .clone()
            .ok_or_else(|| SessionError::Other("the embedded model has no config".into()))?;
        let engine = Engine::new(backend, &config, &weights, EngineOptions::default())?;
        Ok(Self {
            backend: backend.clone(),
            engine,
            stereo: StereoMatchers::new(backend, &SgmConfig::for_points()),
            config,
        })
    }

    /// The adapter's name.
    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    /// Completes one frame: stereo depth from the right image (what `sphere demo`
    /// uses), the dropped points, or none; then the network.
    pub async fn complete(&mut self, f: &FrameFiles) -> Result<Completed, SessionError> {
        let tr = f.calib.tr()?;
        let (points, depth) = match (&f.points, &f.right) {
            (Some(p), _) => (Some(p.clone()), "points (.bin)"),
            (None, Some(right)) => {
                let geom = StereoGeometry::from_calib(&f.calib)
                    .map_err(|e| SessionError::Other(format!("calib: {e}")))?;
                let disp = self
                    .stereo
                    .run_async(&f.left, right)
                    .await
                    .map_err(|e| SessionError::Other(format!("stereo matching: {e}")))?;
                let pts = depth_to_points(&disparity_to_depth(&disp, &geom), &f.calib, &tr);
                (Some(pts), "stereo")
            }
            (None, None) => (None, "none"),
        };
        if self.config.frames.len() != 1 {
            return Err(SessionError::Other(
                "the page runs single-frame models only".into(),
            ));
        }
        let input = FrameInput {
            views: vec![Some(View {
                image: f.left.clone(),
                projection: projection(&p2(&f.calib), &tr, None),
                source: None,
            })],
            points,
        };
        let pred = self.engine.run_async(&input).await?;
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let labels = to_submission_grid(&pred.labels, self.config.output_grid, grid.dims)
            .map_err(|e| SessionError::Other(e.to_string()))?;
        let raw = SEMANTIC_KITTI.to_raw_ids(&labels, Path::new("labels"))?;
        let label_file = voxel_label_bytes(&raw);
        let report = match &f.gt {
            Some((gt, invalid)) => {
                let mut cm = ConfusionMatrix::new(SEMANTIC_KITTI.num_classes());
                cm.add_frame(&labels, gt, invalid)
                    .map_err(|e| SessionError::Other(format!("scoring {}: {e}", f.name)))?;
                let seqs = [sphere::assets::DEMO_SEQUENCE.to_string()];
                let source = if depth == "stereo" { "stereo" } else { "none" };
                Some(Report::new(&SEMANTIC_KITTI, &seqs, 1, &cm).with_depth_source(source))
            }
            None => None,
        };
        let mut stages = vec![0.0; STAGES.len()];
        if let Some(p) = self.engine.profile() {
            for n in &p.nodes {
                stages[stage_index(&n.name)] += n.seconds;
            }
        }
        Ok(Completed {
            name: f.name.clone(),
            view: ViewerFrame {
                sequence: String::new(),
                frame: 0,
                grid,
                pred: Some(labels),
                gt: f.gt.as_ref().map(|(g, _)| g.clone()),
                image: Some(f.left.clone()),
                calib: Some((f.calib.clone(), tr)),
                extras: model_extras(&self.engine, &pred),
            },
            label_file,
            report,
            stages: STAGES.iter().copied().zip(stages).collect(),
            depth,
        })
    }
}

#[cfg(all(test, not(target_arch = "wasm32")))]
mod tests {
    use super::*;
    use sphere::input::{open_sequences, DatasetRoot, DepthChoice, DepthSource, FrameLoader};
    use sphere::input::{JobFrame, StereoSetup};

    /// The page's in-memory frames give the bytes the engine gives through its own
    /// loader on the demo dataset written to disk (stereo depth, as `sphere demo`).
    #[test]
    fn demo_frames_in_memory_equal_the_loader() {
        sphere::gpu::runtime_dir::ensure_runtime_dir();
        let (backend, _) = Backend::open(
            sphere::backend::BackendChoice::Auto,
            &sphere::GpuOptions::default(),
        )
        .expect("a backend");
        let mut session = Session::new(&backend).expect("the embedded model");
        let dir = tempfile::tempdir().unwrap();
        sphere::assets::write_demo_dataset(dir.path()).unwrap();
        let data = DatasetRoot::open(dir.path(), None).unwrap();
        let seqs = open_sequences(&data, &["00".to_string()]).unwrap();
        let depth = DepthSource::resolve(&DepthChoice::Stereo, &data, &seqs, || {
            Ok(StereoSetup {
                backend: backend.clone(),
                config: SgmConfig::for_points(),
            })
        })
        .unwrap();
        let mut loader = FrameLoader::new(&data, &session.config, depth);
        let weights =
            Weights::from_bytes(sphere::assets::DEFAULT_MODEL.unwrap(), "embedded").unwrap();
        let mut engine = Engine::new(
            &backend,
            &session.config,
            &weights,
            EngineOptions::default(),
        )
        .unwrap();
        for frame in [0, 2] {
            let done = pollster::block_on(session.complete(&demo_frame(frame).unwrap())).unwrap();
            let input = loader
                .load(&JobFrame {
                    sequence: "00".into(),
                    frame,
                })
                .unwrap();
            let pred = engine.run(&input).unwrap();
            let grid = VoxelGrid::SEMANTIC_KITTI;
            let want =
                to_submission_grid(&pred.labels, session.config.output_grid, grid.dims).unwrap();
            assert_eq!(done.view.pred.as_ref(), Some(&want), "frame {frame}");
            assert_eq!(done.label_file.len(), grid.len() * 2);
            assert_eq!(done.depth, "stereo");
            assert_eq!(
                done.report.is_some(),
                frame == 0,
                "only frame 0 has ground truth"
            );
        }
        let r = pollster::block_on(session.complete(&demo_frame(0).unwrap()))
            .unwrap()
            .report
            .unwrap();
        assert!(r.miou > 0.1 && r.sc_iou > 0.3, "{} {}", r.miou, r.sc_iou);
    }

    #[test]
    fn dropped_files_need_a_left_image_and_calib() {
        let calib = sphere::assets::demo_file("sequences/00/calib.txt").unwrap();
        let err = dropped_frame(&[("calib.txt".into(), calib.to_vec())])
            .err()
            .unwrap();
        assert!(err.to_string().contains("no left image"), "{err}");
        let png = sphere::assets::demo_file("sequences/00/image_2/000000.png").unwrap();
        let err = dropped_frame(&[("000000.png".into(), png.to_vec())])
            .err()
            .unwrap();
        assert!(err.to_string().contains("no calib.txt"), "{err}");
        let err = dropped_frame(&[("notes.doc".into(), vec![1, 2])])
            .err()
            .unwrap();
        assert!(
            err.to_string().contains("notes.doc: not a frame file"),
            "{err}"
        );
        let right = sphere::assets::demo_file("sequences/00/image_3/000000.png").unwrap();
        let f = dropped_frame(&[
            ("image_2/000000.png".into(), png.to_vec()),
            ("image_3/000000.png".into(), right.to_vec()),
            ("calib.txt".into(), calib.to_vec()),
        ])
        .unwrap();
        assert!(f.right.is_some() && f.points.is_none() && f.gt.is_none());
        assert_eq!((f.left.width, f.left.height), (1241, 376));
    }
}
