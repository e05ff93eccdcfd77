//! A synthetic frame for benchmarks and smoke runs: real KITTI sequence-00 geometry
//! (P2 and Tr, scaled to the config's image), a textured image, a ground plane and a
//! few walls of points. Deterministic; needs no data on disk.

use super::config::Config;
use super::frame::{projections, FrameInput, View};
use crate::data::calib::Mat4;
use crate::data::image::RgbImage;
use crate::selfcheck::random_values;

/// KITTI odometry sequence 00, P2 (cam2 projection), 3x4 row-major.
pub const KITTI_00_P2: [f64; 12] = [
    718.856,
    0.0,
    607.1928,
    45.38225,
    0.0,
    718.856,
    185.2157,
    -0.1130887,
    0.0,
    0.0,
    1.0,
    0.003779761,
];
/// KITTI odometry sequence 00, Tr (velodyne -> cam0).
pub const KITTI_00_TR: Mat4 = [
    [
        4.276802385584e-04,
        -9.999672484946e-01,
        -8.084491683471e-03,
        -1.198459927713e-02,
    ],
    [
        -7.210626507497e-03,
        8.081198471645e-03,
        -9.999413164504e-01,
        -5.403984729748e-02,
    ],
    [
        9.999738645903e-01,
        4.859485810390e-04,
        -7.206933692422e-03,
        -2.921968648686e-01,
    ],
    [0.0, 0.0, 0.0, 1.0],
];

/// A frame for `cfg`: image of the config's crop size (KITTI intrinsics scaled by
/// height / 370), the ego car 1 m further per frame, ~60k points.
pub fn synthetic_frame(cfg: &Config, seed: u64) -> FrameInput {
    let (h, w) = (cfg.image_height, cfg.image_width);
    let s = h as f64 / 370.0;
    let mut p2 = KITTI_00_P2;
    for v in &mut p2[..8] {
        *v *= s;
    }
    let back = cfg.frames.iter().map(|f| -f).max().unwrap_or(0) as usize;
    let poses: Vec<Mat4> = (0..=back)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (k, row) in m.iter_mut().enumerate() {
                row[k] = 1.0;
            }
            m[2][3] = i as f64; // cam0 z is forward
            m
        })
        .collect();
    let noise = random_values(h * w * 3, seed);
    let views = projections(cfg, &p2, &KITTI_00_TR, &poses, back)
        .into_iter()
        .enumerate()
        .map(|(t, m)| {
            m.map(|projection| {
                let data = (0..h * w * 3)
                    .map(|i| {
                        let (r, c) = ((i / 3) / w, (i / 3) % w);
                        let base = if r < h / 2 {
                            170.0
                        } else {
                            90.0 + 40.0 * (((c + 7 * t) / 16) % 2) as f32
                        };
                        (base + 40.0 * noise[i]).clamp(0.0, 255.0) as u8
                    })
                    .collect();
                View {
                    image: RgbImage {
                        width: w as u32,
                        height: h as u32,
                        data,
                    },
                    projection,
                    source: None,
                }
            })
        })
        .collect();
    let mut points = Vec::new();
    let jitter = random_values(2 * 200 * 300, seed + 1);
    for i in 0..200 {
        for j in 0..300 {
            let (x, y) = (
                0.25 * i as f32 + 0.1 * jitter[2 * (i * 300 + j)],
                -25.0 + j as f32 / 6.0,
            );
            let wall = y.abs() > 12.0;
            let z = if wall {
                -1.7 + 0.03 * (i % 100) as f32
            } else {
                -1.7 + 0.05 * jitter[2 * (i * 300 + j) + 1]
            };
            points.push([x, y, z, 0.5]);
        }
    }
    FrameInput {
        views,
        points: Some(points),
    }
}
