//! The prediction projected onto the camera image: every shown voxel's centre through
//! `P2 Tr` into cam2 pixels, nearest voxel first (a depth buffer), blended over the
//! image; and the camera frustum in the LiDAR frame.

use glam::Vec3;

use crate::data::calib::{invert_rigid, Calib, Mat4};
use crate::data::image::RgbImage;
use crate::data::labelmap::LabelMap;
use crate::data::VoxelGrid;

/// `P2 Tr` as a 3x4 matrix: LiDAR point -> homogeneous cam2 pixel.
pub fn lidar_to_pixel(calib: &Calib, tr: &Mat4) -> [[f64; 4]; 3] {
    let p = calib.p[2];
    let mut m = [[0.0; 4]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| p[r][k] * tr[k][c]).sum();
        }
    }
    m
}

fn project(m: &[[f64; 4]; 3], p: [f64; 3]) -> Option<(f64, f64, f64)> {
    let h: Vec<f64> = m
        .iter()
        .map(|r| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3])
        .collect();
    (h[2] > 0.1).then(|| (h[0] / h[2], h[1] / h[2], h[2]))
}

/// The image with each shown class voxel of `labels` (grid layout) drawn as a square
/// splat of its class colour at `alpha`, nearer voxels over farther ones.
pub fn overlay_prediction(
    image: &RgbImage,
    labels: &[u8],
    grid: &VoxelGrid,
    map: &LabelMap,
    calib: &Calib,
    tr: &Mat4,
    alpha: f32,
) -> RgbImage {
    let m = lidar_to_pixel(calib, tr);
    let (w, h) = (image.width as usize, image.height as usize);
    let mut depth = vec![f64::INFINITY; w * h];
    let mut colour = vec![None::<[u8; 3]>; w * h];
    let [nx, ny, nz] = grid.dims;
    let fx = calib.p[2][0][0];
    for x in 0..nx {
        for y in 0..ny {
            for z in 0..nz {
                let c = labels[(x * ny + y) * nz + z];
                if c == 0 || c == 255 {
                    continue;
                }
                let Some(rgb) = map.class_rgb(c) else {
                    continue;
                };
                let centre = [0, 1, 2].map(|k| {
                    grid.origin[k] as f64 + ([x, y, z][k] as f64 + 0.5) * grid.voxel_size as f64
                });
                let Some((u, v, d)) = project(&m, centre) else {
                    continue;
                };
                let r = (0.5 * fx * grid.voxel_size as f64 / d).clamp(0.5, 12.0);
                let (u0, u1) = ((u - r).floor().max(0.0), (u + r).ceil().min(w as f64));
                let (v0, v1) = ((v - r).floor().max(0.0), (v + r).ceil().min(h as f64));
                for py in v0 as usize..v1.max(v0) as usize {
                    for px in u0 as usize..u1.max(u0) as usize {
                        let i = py * w + px;
                        if d < depth[i] {
                            depth[i] = d;
                            colour[i] = Some(rgb);
                        }
                    }
                }
            }
        }
    }
    let mut out = image.clone();
    for (i, c) in colour.iter().enumerate() {
        if let Some(rgb) = c {
            for (o, &c) in out.data[3 * i..3 * i + 3].iter_mut().zip(rgb) {
                *o = (*o as f32 * (1.0 - alpha) + c as f32 * alpha).round() as u8;
            }
        }
    }
    out
}

/// The cam2 centre and the far corners of its view (image corners at `depth` metres),
/// in the LiDAR frame.
pub fn camera_frustum(calib: &Calib, tr: &Mat4, size: (u32, u32), depth: f64) -> (Vec3, [Vec3; 4]) {
    let p = calib.p[2];
    let (fx, fy, cx, cy) = (p[0][0], p[1][1], p[0][2], p[1][2]);
    let tz = p[2][3];
    let t2 = [(p[0][3] - cx * tz) / fx, (p[1][3] - cy * tz) / fy, tz];
    let inv = invert_rigid(&[tr[0], tr[1], tr[2]]);
    let to_lidar = |c2: [f64; 3]| {
        let c0 = [c2[0] - t2[0], c2[1] - t2[1], c2[2] - t2[2]];
        let q: Vec<f32> = (0..3)
            .map(|r| (inv[r][0] * c0[0] + inv[r][1] * c0[1] + inv[r][2] * c0[2] + inv[r][3]) as f32)
            .collect();
        Vec3::new(q[0], q[1], q[2])
    };
    let (w, h) = (size.0 as f64, size.1 as f64);
    let ray = |u: f64, v: f64| to_lidar([(u - cx) * depth / fx, (v - cy) * depth / fy, depth]);
    (
        to_lidar([0.0, 0.0, 0.0]),
        [ray(0.0, 0.0), ray(w, 0.0), ray(w, h), ray(0.0, h)],
    )
}
