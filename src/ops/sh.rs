//! The spherical-harmonics and rotation math of a Gaussian (3DGS conventions): the
//! real SH basis the head's class logits are expanded in (SPEC §4.5) and the rotation
//! matrix of a unit quaternion. shaders/head.wgsl holds the same constants.

pub const SH_C0: f32 = 0.282_094_8;
pub const SH_C1: f32 = 0.488_602_5;
pub const SH_C2: [f32; 5] = [
    1.092_548_5,
    -1.092_548_5,
    0.315_391_57,
    -1.092_548_5,
    0.546_274_2,
];
pub const SH_C3: [f32; 7] = [
    -0.590_043_6,
    2.890_611_4,
    -0.457_045_8,
    0.373_176_33,
    -0.457_045_8,
    1.445_305_7,
    -0.590_043_6,
];

/// Real SH basis of degree <= 3 at a unit direction, 3DGS constants and order.
pub fn sh_basis(d: [f32; 3], degree: usize) -> Vec<f32> {
    let mut out = [0.0f32; 16];
    let n = sh_basis_into(d, degree, &mut out);
    out[..n].to_vec()
}

/// [`sh_basis`] into `out`, returning the number of coefficients, (degree + 1)^2.
pub fn sh_basis_into(d: [f32; 3], degree: usize, out: &mut [f32; 16]) -> usize {
    let [x, y, z] = d;
    out[0] = SH_C0;
    if degree >= 1 {
        out[1..4].copy_from_slice(&[-SH_C1 * y, SH_C1 * z, -SH_C1 * x]);
    }
    if degree >= 2 {
        let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
        out[4..9].copy_from_slice(&[
            SH_C2[0] * xy,
            SH_C2[1] * yz,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * xz,
            SH_C2[4] * (xx - yy),
        ]);
        if degree >= 3 {
            out[9..16].copy_from_slice(&[
                SH_C3[0] * y * (3.0 * xx - yy),
                SH_C3[1] * xy * z,
                SH_C3[2] * y * (4.0 * zz - xx - yy),
                SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
                SH_C3[4] * x * (4.0 * zz - xx - yy),
                SH_C3[5] * z * (xx - yy),
                SH_C3[6] * x * (xx - 3.0 * yy),
            ]);
        }
    }
    (degree.min(3) + 1) * (degree.min(3) + 1)
}

/// Rotation matrix of a unit quaternion (w, x, y, z), 3DGS `build_rotation`.
pub fn rotation(q: &[f32]) -> [[f32; 3]; 3] {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_basis_has_l_plus_one_squared_terms() {
        let d = [0.6, 0.0, 0.8];
        for degree in 0..=3 {
            assert_eq!(sh_basis(d, degree).len(), (degree + 1) * (degree + 1));
        }
        let y = sh_basis(d, 1);
        assert_eq!(y, vec![SH_C0, -0.0, SH_C1 * 0.8, -SH_C1 * 0.6]);
    }

    #[test]
    fn quaternions_rotate_as_3dgs_builds_them() {
        assert_eq!(
            rotation(&[1.0, 0.0, 0.0, 0.0]),
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        );
        // 180 degrees about z: x -> -x, y -> -y.
        let r = rotation(&[0.0, 0.0, 0.0, 1.0]);
        assert_eq!(r, [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]);
    }
}
