//! The one picture builder: the 3D layers of a viewer frame (voxels in the chosen mode,
//! anchors, Gaussians, the camera frustum), drawn by `sphere render` and `sphere view`.

use super::camera::OrbitCamera;
use super::frame::ViewerFrame;
use super::primitives::Layers;
use super::project::camera_frustum;
use super::scene::{
    anchor_instances, ellipsoid_instances, frustum_instances, voxel_instances, Mode, Overlays,
    VoxelStyle,
};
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
