//! SPEC §4.4 voxel branch: `B = block1(F_3D)`, FPN3D with two stride-2 blocks,
//! laterals, trilinear x2 top-down path, and `F_voxel = conv3(T0)`.

use super::build::{Builder, Post, LINEAR, RELU};
use crate::graph::{GraphError, ValueId};
use crate::ops::upsample::Upsample3d;

/// Residual basic block: conv3 (stride s), 3x3x3 conv + BN, add shortcut, ReLU.
fn block(b: &mut Builder, p: &str, x: ValueId, stride: usize) -> Result<ValueId, GraphError> {
    let shortcut = if stride == 1 {
        x
    } else {
        b.conv_bn(
            &format!("{p}.shortcut.conv"),
            &format!("{p}.shortcut.bn"),
            x,
            stride,
            0,
            LINEAR,
        )?
    };
    let h = b.conv_bn(
        &format!("{p}.conv1"),
        &format!("{p}.bn1"),
        x,
        stride,
        1,
        RELU,
    )?;
    let post = Post {
        relu: true,
        residual: Some(shortcut),
    };
    b.conv_bn(&format!("{p}.conv2"), &format!("{p}.bn2"), h, 1, 1, post)
}

/// `F_3D [C, X, Y, Z]` -> `F_voxel [C, X, Y, Z]`.
pub fn voxel_branch(b: &mut Builder, f3d: ValueId) -> Result<ValueId, GraphError> {
    let bb = block(b, "voxel.block1", f3d, 1)?;
    let bb = b.stage("B", bb);
    let d1 = block(b, "voxel.down1", bb, 2)?;
    let d1 = b.stage("D1", d1);
    let d2 = block(b, "voxel.down2", d1, 2)?;
    let d2 = b.stage("D2", d2);
    let t2 = b.conv_bias("voxel.lateral2", d2, 0, LINEAR)?;
    // T1 = lateral1(D1) + up(T2), T0 = lateral0(B) + up(T1): the upsample adds the
    // lateral convolution (`Upsample3d::adding`), so the upsampled tensor is never
    // stored on its own.
    let l1 = b.conv_bias("voxel.lateral1", d1, 0, LINEAR)?;
    let t1 = b.add("voxel.up2", Upsample3d::adding(2), &[t2, l1])?;
    let l0 = b.conv_bias("voxel.lateral0", bb, 0, LINEAR)?;
    let t0 = b.add("voxel.up1", Upsample3d::adding(2), &[t1, l0])?;
    let fv = b.conv_bn("voxel.out.conv", "voxel.out.bn", t0, 1, 1, RELU)?;
    Ok(b.stage("F_voxel", fv))
}
