//! Looking at results: the 3D renderer (voxels, anchors, Gaussians, camera frustum) of
//! `sphere render` and `sphere view`, and 2D pictures (bird's-eye, height slices, the
//! prediction projected onto the camera image).

pub mod app;
pub mod bev;
pub mod camera;
pub mod frame;
pub mod picture;
pub mod primitives;
pub mod project;
pub mod render;
pub mod scene;
