//! `sphere render`: the viewer's pictures without a window — the 3D view (voxels in a
//! mode, anchors, Gaussians, frustum), the bird's-eye view, a height slice, or the
//! prediction projected onto the camera image — written as PNG.
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use sphere::assets::{write_demo_dataset, DEMO_SEQUENCE};
use sphere::backend::Backend;
use sphere::data::image::write_rgb_png;
use sphere::data::Dataset;
use sphere::input::{DatasetRoot, DepthChoice, DepthSource, FrameLoader, StereoSetup};
use sphere::model::{Engine, EngineOptions};
use sphere::stereo::SgmConfig;
use sphere::viewer::frame::{FrameSource, PredictionSource};
use sphere::viewer::picture::{draw_picture, PictureOptions};
pub use sphere::viewer::picture::{style_for, Picture};
use sphere::viewer::scene::{Mode, Overlays};

use super::common::BackendArgs;
use sphere::complete::{check_classes, load_weights};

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

pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let backend = args.frame.backend.open()?;
    let (mut src, _tmp) = args.frame.open(&backend)?;
    let seq = src.files.name.clone();
    let map = src.map;
    let f = src.load(args.frame.frame)?;
    let options = PictureOptions {
        picture: args.view,
        style: style_for(args.mode, &args.hide, args.fov, map)?,
        overlays: Overlays {
            anchors: args.anchors,
            gaussians: args.gaussians,
            sigma: args.sigma,
            frustum: args.frustum,
        },
        width: args.width,
        height: args.height,
        yaw: args.yaw,
        pitch: args.pitch,
        distance: args.distance,
        top: args.top,
        flat: args.flat,
        slice_z: args.slice_z,
    };
    let picture = draw_picture(&backend, &f, map, &options)?;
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
