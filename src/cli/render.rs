//! `sphere render`: the viewer's pictures without a window — the 3D view (voxels in a
//! mode, anchors, Gaussians, frustum), the bird's-eye view, a height slice, or the
//! prediction projected onto the camera image — written as PNG.
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use sphere::assets::{write_demo_dataset, DEMO_SEQUENCE};
use sphere::backend::Backend;
use sphere::data::image::write_rgb_png;
use sphere::data::{Dataset, LabelMap};
use sphere::input::{DatasetRoot, DepthChoice, DepthSource, FrameLoader, StereoSetup};
use sphere::model::{Engine, EngineOptions};
use sphere::stereo::SgmConfig;
use sphere::viewer::bev::{birds_eye, height_slice, side_by_side};
use sphere::viewer::frame::{FrameSource, PredictionSource};
use sphere::viewer::picture::{camera_for, frame_layers};
use sphere::viewer::project::overlay_prediction;
use sphere::viewer::render::{Renderer, Shading};
use sphere::viewer::scene::{Mode, Overlays, VoxelStyle};

use super::common::BackendArgs;
use sphere::complete::{check_classes, load_weights};

/// Which picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, ValueEnum)]
pub enum Picture {
    /// The 3D view.
    #[default]
    Scene,
    /// Bird's-eye view (highest voxel per column).
    Bev,
    /// One height slice (--slice-z).
    Slice,
    /// The prediction projected onto the camera image.
    Image,
}

/// Which frame and what to show (shared with `sphere view`).
#[derive(Args, Debug, Clone)]
pub struct FrameArgs {
    /// Dataset root, either layout (default: the embedded demo sequence, written to a
    /// temp dir).
    #[arg(long, value_name = "ROOT")]
    pub data: Option<PathBuf>,
    /// Sequence: a directory name or a short name (default: the first of the root).
    #[arg(long)]
    pub sequence: Option<String>,
    #[arg(long, default_value_t = 0)]
    pub frame: u32,
    /// Prediction: a .label file or a `sphere complete` output root (default: run the
    /// model on the frame; `none` for ground truth only).
    #[arg(long, value_name = "FILE|DIR|none")]
    pub pred: Option<String>,
    /// Weights for running the model (default: the embedded model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Depth source when the model runs (as `sphere complete --depth`; default stereo).
    #[arg(long, value_name = "stereo|DIR|velodyne|none")]
    pub depth: Option<DepthChoice>,
    /// Label map: semantickitti or kitti360 (default: the root's layout's).
    #[arg(long)]
    pub dataset: Option<Dataset>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

impl FrameArgs {
    pub fn source(&self) -> PredictionSource {
        match self.pred.as_deref() {
            None => PredictionSource::Model,
            Some("none") => PredictionSource::None,
            Some(p) => PredictionSource::Path(PathBuf::from(p)),
        }
    }

    /// The dataset root, writing the demo sequence when none was given.
    pub fn root(&self) -> anyhow::Result<(PathBuf, Option<tempfile::TempDir>)> {
        match &self.data {
            Some(d) => Ok((d.clone(), None)),
            None => {
                let tmp = tempfile::tempdir().context("creating a temp dir for the demo")?;
                write_demo_dataset(tmp.path())?;
                Ok((tmp.path().to_path_buf(), Some(tmp)))
            }
        }
    }

    /// The frames' source: the dataset and sequence, and — when the prediction comes
    /// from the model — the engine and its frame loader with the depth source.
    pub fn open(
        &self,
        backend: &Backend,
    ) -> anyhow::Result<(FrameSource, Option<tempfile::TempDir>)> {
        let (root, tmp) = self.root()?;
        let data = DatasetRoot::open(&root, self.dataset)?;
        let name = match (&self.sequence, &self.data) {
            (Some(s), _) => s.clone(),
            (None, None) => DEMO_SEQUENCE.to_string(),
            (None, Some(_)) => data
                .available()
                .into_iter()
                .next()
                .with_context(|| format!("{}: no sequences", data.sequences_dir().display()))?,
        };
        let files = data.sequence(&name)?;
        files.require_images()?;
        let source = self.source();
        let model = if matches!(source, PredictionSource::Model) {
            let weights = load_weights(self.weights.as_deref())?;
            let cfg = weights
                .config
                .clone()
                .context("the weights carry no sphere.config metadata")?;
            check_classes(&cfg, &data)?;
            let depth = DepthSource::resolve(
                &self.depth.clone().unwrap_or_default(),
                &data,
                std::slice::from_ref(&files),
                || {
                    Ok(StereoSetup {
                        backend: backend.clone(),
                        config: SgmConfig::for_points(),
                    })
                },
            )?;
            let engine = Engine::new(backend, &cfg, &weights, EngineOptions::default())?;
            let loader = FrameLoader::new(&data, &cfg, depth);
            Some((engine, loader))
        } else {
            None
        };
        let map = data.dataset.label_map();
        Ok((FrameSource::new(files, map, source, model), tmp))
    }
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub frame: FrameArgs,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t)]
    pub view: Picture,
    #[arg(long, value_enum, default_value_t)]
    pub mode: Mode,
    /// Draw the Gaussians as ellipsoids.
    #[arg(long)]
    pub gaussians: bool,
    /// Ellipsoid size in standard deviations.
    #[arg(long, default_value_t = 1.0)]
    pub sigma: f32,
    /// Draw the anchors (coloured by similarity score, blue lowest to red highest).
    #[arg(long)]
    pub anchors: bool,
    /// Dim the voxels outside the camera's view.
    #[arg(long)]
    pub fov: bool,
    /// Draw the camera frustum.
    #[arg(long)]
    pub frustum: bool,
    /// Classes not to draw, by name (e.g. road,terrain).
    #[arg(long, value_delimiter = ',')]
    pub hide: Vec<String>,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// Camera heading in degrees (180 = from behind the car).
    #[arg(long)]
    pub yaw: Option<f32>,
    /// Camera elevation in degrees.
    #[arg(long)]
    pub pitch: Option<f32>,
    /// Camera distance in metres.
    #[arg(long)]
    pub distance: Option<f32>,
    /// Orthographic, straight down.
    #[arg(long)]
    pub top: bool,
    /// Flat colours (no lighting): class colours exactly as in the palette.
    #[arg(long)]
    pub flat: bool,
    /// Height index of --view slice.
    #[arg(long, default_value_t = 4)]
    pub slice_z: usize,
}

/// The voxel style of a mode with `hide` (class names of `map`) hidden.
pub fn style_for(
    mode: Mode,
    hide: &[String],
    fov: bool,
    map: &LabelMap,
) -> anyhow::Result<VoxelStyle> {
    let mut style = VoxelStyle {
        mode,
        dim_outside_fov: fov,
        ..Default::default()
    };
    for name in hide {
        let c = (0..map.num_classes() as u8)
            .find(|&c| map.class_name(c) == Some(name.as_str()))
            .with_context(|| format!("--hide {name:?}: no such class"))?;
        style.hidden[c as usize] = true;
    }
    Ok(style)
}

pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let backend = args.frame.backend.open()?;
    let (mut src, _tmp) = args.frame.open(&backend)?;
    let seq = src.files.name.clone();
    let map = src.map;
    let f = src.load(args.frame.frame)?;
    let style = style_for(args.mode, &args.hide, args.fov, map)?;
    let labels_for = |mode: Mode| match mode {
        Mode::GroundTruth => f.gt.as_ref(),
        _ => f.pred.as_ref().or(f.gt.as_ref()),
    };
    let dims = f.grid.dims;
    let picture = match args.view {
        Picture::Bev | Picture::Slice => {
            let draw = |l: &Vec<u8>| match args.view {
                Picture::Bev => birds_eye(l, dims, map, 2),
                _ => height_slice(l, dims, map, args.slice_z, 2),
            };
            match args.mode {
                Mode::SideBySide => {
                    let (p, g) = (f.pred.as_ref(), f.gt.as_ref());
                    let (p, g) = p
                        .zip(g)
                        .context("side by side needs a prediction and ground truth")?;
                    side_by_side(&[draw(p), draw(g)], 16)
                }
                m => draw(labels_for(m).context("no labels to draw")?),
            }
        }
        Picture::Image => {
            let img = f.image.as_ref().context("the frame has no left image")?;
            let (calib, tr) = f
                .calib
                .as_ref()
                .context("the frame has no calibration with Tr")?;
            let labels = labels_for(args.mode).context("no labels to draw")?;
            overlay_prediction(img, labels, &f.grid, map, calib, tr, 0.6)
        }
        Picture::Scene => {
            let ctx = match &backend {
                Backend::Gpu(ctx) => ctx.clone(),
                Backend::Cpu => anyhow::bail!("the 3D view needs a GPU adapter (or llvmpipe)"),
            };
            let mut renderer =
                Renderer::new(&ctx.device, &ctx.queue, wgpu::TextureFormat::Rgba8Unorm);
            if args.flat {
                renderer.shading = Shading::Flat;
            }
            let overlays = Overlays {
                anchors: args.anchors,
                gaussians: args.gaussians,
                sigma: args.sigma,
                frustum: args.frustum,
            };
            if (args.anchors || args.gaussians) && f.extras.feature.is_none() {
                anyhow::bail!("--anchors and --gaussians need the model to run (leave out --pred)");
            }
            let layers = frame_layers(&f, map, &style, &overlays);
            let mut cam = camera_for(&f.grid, args.mode, args.top);
            if let Some(y) = args.yaw {
                cam.yaw = y;
            }
            if let Some(p) = args.pitch {
                cam.pitch = p;
            }
            if let Some(d) = args.distance {
                cam.distance = d;
            }
            renderer.render_image(&cam, &layers, args.width, args.height)
        }
    };
    write_rgb_png(&args.out, &picture)?;
    println!(
        "{}x{} picture of sequence {seq} frame {} written to {}, drawn on {}",
        picture.width,
        picture.height,
        f.frame,
        args.out.display(),
        backend.name()
    );
    Ok(())
}
