//! SPEC §4.2 lifting and §4.3 depth branch: `F_lift` from the frames' image features,
//! `F_depth` from the occupancy prior, fused into `F_3D`.

use super::build::{Builder, RELU};
use super::config::{Config, IMAGE_STRIDE, ORIGIN};
use crate::graph::{GraphError, ValueId};
use crate::ops::conv::Conv;
use crate::ops::lift::Lift;
use crate::tensor::HostTensor;

/// `features [T, C, Hf, Wf]`, `projections [T, 16]` -> `(F_lift [C, X, Y, Z], fov_mask)`.
pub fn lift(
    b: &mut Builder,
    cfg: &Config,
    features: ValueId,
    projections: ValueId,
) -> Result<(ValueId, ValueId), GraphError> {
    let op = Lift {
        grid: cfg.feature_grid,
        origin: ORIGIN,
        voxel_size: cfg.feature_voxel_size(),
        image: [cfg.image_height, cfg.image_width],
        stride: IMAGE_STRIDE,
    };
    let out = b.node("lift", op, &[features, projections])?;
    Ok((b.stage("F_lift", out[0]), b.stage("fov_mask", out[1])))
}

/// `F_3D = lift.fuse(concat(F_lift, F_depth))`, with `F_depth` from the occupancy `O`.
/// The concat is never built: the fuse conv is split into its F_lift and F_depth
/// input channels, and the first half is added through the second's residual input.
pub fn fuse(
    b: &mut Builder,
    cfg: &Config,
    f_lift: ValueId,
    occupancy: Option<ValueId>,
) -> Result<ValueId, GraphError> {
    let c = cfg.channels;
    let w = b.w.get("lift.fuse.weight");
    let bias = b.w.values("lift.fuse.bias");
    let cin = w.shape[1];
    let split = |from: usize, to: usize| {
        let mut v = Vec::with_capacity(c * (to - from));
        for o in 0..c {
            v.extend_from_slice(&w.as_f32()[o * cin + from..o * cin + to]);
        }
        HostTensor::f32(&[c, to - from, 1, 1, 1], v)
    };
    let main = Conv::new(split(0, c), Some(bias), 1, 0);
    let f3d = match occupancy {
        Some(o) => {
            let d = b.conv_bn("depth.conv1", "depth.bn1", o, 1, 1, RELU)?;
            let d = b.conv_bn("depth.conv2", "depth.bn2", d, 1, 1, RELU)?;
            let d = b.stage("F_depth", d);
            // F_3D = (W_lift F_lift + b) + W_depth F_depth: the lifted half first, so
            // that F_lift is freed before F_3D exists (two feature grids live at once,
            // not three), then the depth half with the lifted half as its residual.
            let lifted = b.conv("lift.fuse.lifted", main, &[f_lift])?;
            let part = Conv::new(split(c, cin), None, 1, 0).with_residual(true);
            b.conv("lift.fuse", part, &[d, lifted])?
        }
        None => b.conv("lift.fuse", main, &[f_lift])?,
    };
    Ok(b.stage("F_3D", f3d))
}
