//! SSCBench-KITTI-360 defaults (SPEC §6): the 19 classes live in
//! [`super::labelmap::KITTI360`]; this module holds the fixed camera used when no calib
//! file is given.
//!
//! Values: KITTI-360 `calibration/perspective.txt`, `P_rect_00` (rectified left
//! perspective camera, 1408x376), and `calibration/calib_cam_to_velo.txt`. These are the
//! constants that SSCBench-based KITTI-360 loaders hard-code in `read_calib()`
//! (P = [[552.554261, 0, 682.049453, 0], [0, 552.554261, 238.769549, 0], [0, 0, 1, 0]],
//! velodyne pose from cam0 inverted to get `Tr`).
use std::path::PathBuf;

use super::calib::{invert_rigid, Calib, Intrinsics, Mat34};

/// Image size (width, height) of the KITTI-360 left perspective camera.
pub const IMAGE_SIZE: (u32, u32) = (1408, 376);

/// `P_rect_00` of KITTI-360.
pub const P_RECT_00: Mat34 = [
    [552.554261, 0.0, 682.049453, 0.0],
    [0.0, 552.554261, 238.769549, 0.0],
    [0.0, 0.0, 1.0, 0.0],
];

/// cam0 -> velodyne of KITTI-360 (`calib_cam_to_velo.txt`).
pub const CAM_TO_VELO: Mat34 = [
    [0.04307104361, -0.08829286498, 0.995162929, 0.8043914418],
    [-0.999004371, 0.007784614041, 0.04392796942, 0.2993489574],
    [-0.01162548558, -0.9960641394, -0.08786966659, -0.1770225824],
];

/// The default intrinsics (fx = fy = 552.554261, cx = 682.049453, cy = 238.769549).
pub fn default_intrinsics() -> Intrinsics {
    Intrinsics {
        fx: P_RECT_00[0][0],
        fy: P_RECT_00[1][1],
        cx: P_RECT_00[0][2],
        cy: P_RECT_00[1][2],
    }
}

/// A [`Calib`] for KITTI-360 without a calib file: every `P` is `P_RECT_00` (SSCBench
/// uses the one left camera as its "P2") and `Tr` is velodyne -> cam0.
pub fn default_calib() -> Calib {
    Calib {
        p: [P_RECT_00; 4],
        tr: Some(invert_rigid(&CAM_TO_VELO)),
        source: PathBuf::from("<built-in SSCBench-KITTI-360 calibration>"),
    }
}
