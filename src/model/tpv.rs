//! SPEC §4.4 TPV branch: max-pooled planes, two 2D conv3 per plane, per-voxel softmax
//! weights from F_voxel, then the weighted plane sum, the fusion and the similarity.

use super::build::{Builder, LINEAR, RELU};
use super::config::{Config, Similarity};
use crate::graph::{GraphError, ValueId};
use crate::ops::pool::MaxAxis;
use crate::ops::reduce::Softmax;
use crate::ops::tpv::TpvFuse;

/// Returns `(F_fused, M_sim)`.
pub fn tpv_branch(
    b: &mut Builder,
    cfg: &Config,
    f3d: ValueId,
    f_voxel: ValueId,
) -> Result<(ValueId, ValueId), GraphError> {
    // (plane, axis pooled away): XY = max over Z, YZ = max over X, ZX = max over Y
    // (stored [C, X, Z]; the plane conv's h axis is the plane's first axis).
    let mut planes = Vec::new();
    for (name, axis, pool_name, out_name) in [
        ("xy", 3, "Pool_XY", "F_XY"),
        ("yz", 1, "Pool_YZ", "F_YZ"),
        ("zx", 2, "Pool_ZX", "F_ZX"),
    ] {
        let pooled = b.add(&format!("tpv.{name}.pool"), MaxAxis { axis }, &[f3d])?;
        let pooled = b.stage(pool_name, pooled);
        let h = b.conv_bn(
            &format!("tpv.{name}.conv1"),
            &format!("tpv.{name}.bn1"),
            pooled,
            1,
            1,
            RELU,
        )?;
        let h = b.conv_bn(
            &format!("tpv.{name}.conv2"),
            &format!("tpv.{name}.bn2"),
            h,
            1,
            1,
            RELU,
        )?;
        planes.push(b.stage(out_name, h));
    }
    let logits = b.conv_bias("tpv.weight", f_voxel, 0, LINEAR)?;
    let w = b.add("tpv.softmax", Softmax, &[logits])?;
    let w = b.stage("w", w);
    let op = TpvFuse {
        cosine: cfg.similarity == Similarity::Cosine,
    };
    let out = b.node(
        "tpv.fuse",
        op,
        &[w, planes[0], planes[1], planes[2], f_voxel],
    )?;
    b.stage("F_tpv", out[0]);
    Ok((b.stage("F_fused", out[1]), b.stage("M_sim", out[2])))
}
