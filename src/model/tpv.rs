//! SPEC §4.4 TPV branch: max-pooled planes, two 2D conv3 per plane, per-voxel softmax
//! weights from F_voxel, then the weighted plane sum, the fusion and the similarity.

use super::build::{Builder, LINEAR, RELU};
use super::config::{Config, Similarity};
use crate::graph::{GraphError, ValueId};
use crate::ops::pool::MaxAxis;
use crate::ops::reduce::Softmax;
use crate::ops::tpv::TpvFuse;

/// The three planes `F_XY, F_YZ, F_ZX` of `F_3D`. The engine builds them before the
/// voxel branch: they need only `F_3D`, so it can be freed once the voxel branch's first
/// block has read it, instead of living through the whole voxel branch.
pub fn tpv_planes(b: &mut Builder, f3d: ValueId) -> Result<[ValueId; 3], GraphError> {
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
    Ok([planes[0], planes[1], planes[2]])
}

/// The weighted plane sum, the fusion with `F_voxel` and the similarity: returns
/// `(F_fused, M_sim)`. `F_tpv` is a stage only with `keep_tpv` (the stage dumps).
pub fn tpv_fuse(
    b: &mut Builder,
    cfg: &Config,
    planes: [ValueId; 3],
    f_voxel: ValueId,
    keep_tpv: bool,
) -> Result<(ValueId, ValueId), GraphError> {
    let logits = b.conv_bias("tpv.weight", f_voxel, 0, LINEAR)?;
    let w = b.add("tpv.softmax", Softmax, &[logits])?;
    let w = b.stage("w", w);
    let op = TpvFuse {
        cosine: cfg.similarity == Similarity::Cosine,
        keep_tpv,
    };
    let out = b.node(
        "tpv.fuse",
        op,
        &[w, planes[0], planes[1], planes[2], f_voxel],
    )?;
    if keep_tpv {
        b.stage("F_tpv", out[2]);
    }
    Ok((b.stage("F_fused", out[0]), b.stage("M_sim", out[1])))
}
