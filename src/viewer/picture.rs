//! The one picture builder: the 3D layers of a viewer frame (voxels in the chosen mode,
//! anchors, Gaussians, the camera frustum), drawn by `sphere render` and `sphere view`,
//! and the pictures of `sphere render` (and the Python package's `render`).

use super::bev::{birds_eye, height_slice, side_by_side};
use super::camera::OrbitCamera;
use super::frame::ViewerFrame;
use super::primitives::Layers;
use super::project::camera_frustum;
use super::project::overlay_prediction;
use super::render::{Renderer, Shading};
use super::scene::{
    anchor_instances, ellipsoid_instances, frustum_instances, voxel_instances, Mode, Overlays,
    VoxelStyle,
};
use crate::data::image::RgbImage;
use crate::data::labelmap::LabelMap;
use crate::data::VoxelGrid;

/// The 3D layers of a frame.
pub fn frame_layers(
    f: &ViewerFrame,
    map: &LabelMap,
    style: &VoxelStyle,
    overlays: &Overlays,
) -> Layers {
    let fov = f
        .extras
        .feature
        .as_ref()
        .filter(|_| !f.extras.fov.is_empty())
        .map(|g| (f.extras.fov.as_slice(), g.dims));
    let mut cubes = voxel_instances(&f.grid, f.pred.as_deref(), f.gt.as_deref(), fov, map, style);
    if overlays.anchors {
        if let Some(feature) = &f.extras.feature {
            cubes.extend(anchor_instances(
                feature,
                &f.extras.anchors,
                &f.extras.anchor_scores,
            ));
        }
    }
    if overlays.frustum {
        if let (Some((calib, tr)), Some(img)) = (&f.calib, &f.image) {
            let (apex, corners) = camera_frustum(calib, tr, (img.width, img.height), 50.0);
            cubes.extend(frustum_instances(apex, corners, [240, 240, 240]));
        }
    }
    let spheres = if overlays.gaussians {
        ellipsoid_instances(&f.extras.gaussians, overlays.sigma, map, &style.hidden)
    } else {
        Vec::new()
    };
    Layers { cubes, spheres }
}

/// The camera of the 3D view for a grid and the options.
pub fn camera_for(grid: &VoxelGrid, mode: Mode, top: bool) -> OrbitCamera {
    let ext = grid.dims[0] as f32 * grid.voxel_size;
    let mut centre = glam::Vec3::from_array(grid.origin)
        + glam::Vec3::new(ext / 2.0, grid.dims[1] as f32 * grid.voxel_size / 2.0, 1.0);
    let mut extent = ext;
    if mode == Mode::SideBySide {
        centre.y -= grid.dims[1] as f32 * grid.voxel_size * 0.54;
        extent *= 1.6;
    }
    if top {
        OrbitCamera::top_down(centre, extent * 1.05)
    } else {
        OrbitCamera::default_for(centre, extent)
    }
}

/// Which picture [`draw_picture`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Picture {
    /// The 3D view.
    #[default]
    Scene,
    /// Bird's-eye view (highest voxel per column).
    Bev,
    /// One height slice.
    Slice,
    /// The prediction projected onto the camera image.
    Image,
}

/// Everything a picture needs besides the frame: `sphere render`'s options.
#[derive(Clone, Debug)]
pub struct PictureOptions {
    pub picture: Picture,
    pub style: VoxelStyle,
    pub overlays: Overlays,
    pub width: u32,
    pub height: u32,
    /// Camera heading, elevation (degrees) and distance (metres) instead of the
    /// mode's defaults.
    pub yaw: Option<f32>,
    pub pitch: Option<f32>,
    pub distance: Option<f32>,
    /// Orthographic, straight down.
    pub top: bool,
    /// Flat colours (no lighting).
    pub flat: bool,
    /// Height index of the slice picture.
    pub slice_z: usize,
}

impl Default for PictureOptions {
    fn default() -> Self {
        Self {
            picture: Picture::Scene,
            style: VoxelStyle::default(),
            overlays: Overlays::default(),
            width: 1280,
            height: 720,
            yaw: None,
            pitch: None,
            distance: None,
            top: false,
            flat: false,
            slice_z: 4,
        }
    }
}

/// Why a picture cannot be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    #[error("{0}")]
    Missing(&'static str),
    #[error("the 3D view needs a GPU adapter (or llvmpipe); the backend is the cpu")]
    NoGpu,
    #[error("no class named {name:?} (the classes are {known})")]
    UnknownClass { name: String, known: String },
}

/// The voxel style of `mode` with the classes named in `hide` hidden.
pub fn style_for(
    mode: Mode,
    hide: &[String],
    dim_outside_fov: bool,
    map: &LabelMap,
) -> Result<VoxelStyle, PictureError> {
    let mut style = VoxelStyle {
        mode,
        dim_outside_fov,
        ..Default::default()
    };
    for name in hide {
        let c = (0..map.num_classes() as u8)
            .find(|&c| map.class_name(c) == Some(name.as_str()))
            .ok_or_else(|| PictureError::UnknownClass {
                name: name.clone(),
                known: (0..map.num_classes() as u8)
                    .filter_map(|c| map.class_name(c))
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        style.hidden[c as usize] = true;
    }
    Ok(style)
}

/// Draws one picture of a frame (what `sphere render` writes): the 3D view on the
/// backend's GPU, or the bird's-eye view, a height slice or the camera overlay on the
/// host.
pub fn draw_picture(
    backend: &crate::backend::Backend,
    f: &ViewerFrame,
    map: &LabelMap,
    opts: &PictureOptions,
) -> Result<RgbImage, PictureError> {
    let mode = opts.style.mode;
    let labels_for = |mode: Mode| match mode {
        Mode::GroundTruth => f.gt.as_ref(),
        _ => f.pred.as_ref().or(f.gt.as_ref()),
    };
    let dims = f.grid.dims;
    Ok(match opts.picture {
        Picture::Bev | Picture::Slice => {
            let draw = |l: &Vec<u8>| match opts.picture {
                Picture::Bev => birds_eye(l, dims, map, 2),
                _ => height_slice(l, dims, map, opts.slice_z, 2),
            };
            match mode {
                Mode::SideBySide => {
                    let (p, g) =
                        f.pred
                            .as_ref()
                            .zip(f.gt.as_ref())
                            .ok_or(PictureError::Missing(
                                "side by side needs a prediction and ground truth",
                            ))?;
                    side_by_side(&[draw(p), draw(g)], 16)
                }
                m => draw(labels_for(m).ok_or(PictureError::Missing("no labels to draw"))?),
            }
        }
        Picture::Image => {
            let img = f
                .image
                .as_ref()
                .ok_or(PictureError::Missing("the frame has no left image"))?;
            let (calib, tr) = f.calib.as_ref().ok_or(PictureError::Missing(
                "the frame has no calibration with Tr",
            ))?;
            let labels = labels_for(mode).ok_or(PictureError::Missing("no labels to draw"))?;
            overlay_prediction(img, labels, &f.grid, map, calib, tr, 0.6)
        }
        Picture::Scene => {
            let crate::backend::Backend::Gpu(ctx) = backend else {
                return Err(PictureError::NoGpu);
            };
            let mut renderer =
                Renderer::new(&ctx.device, &ctx.queue, wgpu::TextureFormat::Rgba8Unorm);
            if opts.flat {
                renderer.shading = Shading::Flat;
            }
            if (opts.overlays.anchors || opts.overlays.gaussians) && f.extras.feature.is_none() {
                return Err(PictureError::Missing(
                    "anchors and Gaussians need the model to run on the frame",
                ));
            }
            let layers = frame_layers(f, map, &opts.style, &opts.overlays);
            let mut cam = camera_for(&f.grid, mode, opts.top);
            if let Some(y) = opts.yaw {
                cam.yaw = y;
            }
            if let Some(p) = opts.pitch {
                cam.pitch = p;
            }
            if let Some(d) = opts.distance {
                cam.distance = d;
            }
            renderer.render_image(&cam, &layers, opts.width, opts.height)
        }
    })
}
