//! Where the voxel grid sits in the velodyne frame (SPEC §1, §3).
//!
//! The origin is data, not a constant: the SemanticKITTI voxel release published before
//! August 2020 is shifted one voxel up in z (semantic-kitti-api issue #49), so its grid
//! starts at z = -2.2 m instead of -2.0 m. Callers pick the grid that matches their files.

/// A regular grid of cubic voxels, flat index `(x * Y + y) * Z + z` (z fastest).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelGrid {
    /// Number of voxels along x (forward), y (left), z (up).
    pub dims: [usize; 3],
    /// Edge length of a voxel in metres.
    pub voxel_size: f32,
    /// Metric position (velodyne frame) of the corner of voxel (0, 0, 0).
    pub origin: [f32; 3],
}

/// SemanticKITTI grid dims: 256 x 256 x 32 (SPEC §1).
pub const SEMANTIC_KITTI_DIMS: [usize; 3] = [256, 256, 32];
/// SemanticKITTI voxel edge: 0.2 m (SPEC §1).
pub const SEMANTIC_KITTI_VOXEL_SIZE: f32 = 0.2;

impl VoxelGrid {
    /// The grid of SPEC §1 and of the current (post-August-2020) SemanticKITTI voxel
    /// release: origin (0, -25.6, -2.0).
    pub const SEMANTIC_KITTI: VoxelGrid = VoxelGrid {
        dims: SEMANTIC_KITTI_DIMS,
        voxel_size: SEMANTIC_KITTI_VOXEL_SIZE,
        origin: [0.0, -25.6, -2.0],
    };

    /// The grid of the pre-fix SemanticKITTI voxel release, one voxel higher:
    /// origin (0, -25.6, -2.2). The sample voxel files in `shared/data` are of this release.
    pub const SEMANTIC_KITTI_PRE_FIX: VoxelGrid = VoxelGrid {
        dims: SEMANTIC_KITTI_DIMS,
        voxel_size: SEMANTIC_KITTI_VOXEL_SIZE,
        origin: [0.0, -25.6, -2.2],
    };

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True for a grid with no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flat index of voxel (x, y, z).
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (x * self.dims[1] + y) * self.dims[2] + z
    }

    /// Voxel coordinates of a flat index.
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let z = index % self.dims[2];
        let y = (index / self.dims[2]) % self.dims[1];
        let x = index / (self.dims[2] * self.dims[1]);
        [x, y, z]
    }

    /// Metric centre of the voxel with flat index `index`.
    pub fn centre(&self, index: usize) -> [f32; 3] {
        let c = self.coords(index);
        std::array::from_fn(|a| self.origin[a] + (c[a] as f32 + 0.5) * self.voxel_size)
    }

    /// Flat index of the voxel holding metric point `p`, or `None` outside the grid.
    pub fn voxel_of(&self, p: [f32; 3]) -> Option<usize> {
        let mut c = [0usize; 3];
        for a in 0..3 {
            // f64 so that points near a voxel boundary land where exact arithmetic puts them.
            let v = ((f64::from(p[a]) - f64::from(self.origin[a])) / f64::from(self.voxel_size))
                .floor();
            if !(v >= 0.0 && v < self.dims[a] as f64) {
                return None;
            }
            c[a] = v as usize;
        }
        Some(self.index(c[0], c[1], c[2]))
    }
}

/// A model output grid that does not divide the submission grid.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("output grid {from:?} does not divide the submission grid {to:?}")]
pub struct GridMismatch {
    pub from: [usize; 3],
    pub to: [usize; 3],
}

/// Nearest-neighbour upsampling of a class grid to the submission grid (a `tiny`
/// model predicts 64 x 64 x 8; the official files are 256 x 256 x 32).
pub fn to_submission_grid(
    labels: &[u8],
    from: [usize; 3],
    to: [usize; 3],
) -> Result<Vec<u8>, GridMismatch> {
    if from == to {
        return Ok(labels.to_vec());
    }
    if (0..3).any(|k| from[k] == 0 || !to[k].is_multiple_of(from[k])) {
        return Err(GridMismatch { from, to });
    }
    let f = [to[0] / from[0], to[1] / from[1], to[2] / from[2]];
    let mut out = vec![0u8; to.iter().product()];
    for a in 0..to[0] {
        for b in 0..to[1] {
            for c in 0..to[2] {
                out[(a * to[1] + b) * to[2] + c] =
                    labels[((a / f[0]) * from[1] + b / f[1]) * from[2] + c / f[2]];
            }
        }
    }
    Ok(out)
}
