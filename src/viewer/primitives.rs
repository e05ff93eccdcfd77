//! What a 3D picture is made of: mesh instances (the renderer's vertex input), the
//! Gaussians as ellipsoids, and the two layers of one picture. A leaf module: the
//! frame, scene and renderer modules all build on it.

use glam::{Mat3, Quat, Vec3};

/// One mesh instance: `world = center + axes * vertex` (axes as columns), and the
/// normal matrix for shading.
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Instance {
    pub center: [f32; 3],
    pub _pad0: f32,
    pub axes: [[f32; 4]; 3],
    pub normal: [[f32; 4]; 3],
    pub color: [f32; 4],
}

impl Instance {
    pub fn new(center: Vec3, axes: Mat3, rgb: [u8; 3], alpha: f32) -> Self {
        let n = axes.inverse().transpose();
        let col = |m: Mat3, i: usize| {
            let c = m.col(i);
            [c.x, c.y, c.z, 0.0]
        };
        Self {
            center: center.to_array(),
            _pad0: 0.0,
            axes: [col(axes, 0), col(axes, 1), col(axes, 2)],
            normal: [col(n, 0), col(n, 1), col(n, 2)],
            color: [
                rgb[0] as f32 / 255.0,
                rgb[1] as f32 / 255.0,
                rgb[2] as f32 / 255.0,
                alpha,
            ],
        }
    }

    /// An axis-aligned box of half-extents `half`.
    pub fn cuboid(center: Vec3, half: Vec3, rgb: [u8; 3], alpha: f32) -> Self {
        Self::new(center, Mat3::from_diagonal(half), rgb, alpha)
    }
}

/// A Gaussian to draw: mean (metres), per-axis sigma (metres), rotation, opacity,
/// class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipsoid {
    pub mean: Vec3,
    pub sigma: Vec3,
    pub rotation: Quat,
    pub opacity: f32,
    pub class: u8,
}

/// What one picture holds.
#[derive(Clone, Debug, Default)]
pub struct Layers {
    /// Opaque cubes.
    pub cubes: Vec<Instance>,
    /// Translucent spheres (ellipsoids), alpha from their colour.
    pub spheres: Vec<Instance>,
}
