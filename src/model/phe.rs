//! SPEC §4.5 physical-aware harmonics enhancement and the voxel head: SH expansion of
//! the anchor features, Gaussian-to-voxel splatting fused with the voxel head
//! (upsample, LayerNorm, linear) and the argmax.

use std::sync::Arc;

use super::build::Builder;
use super::config::Config;
use crate::graph::{GraphError, ValueId};
use crate::ops::head::HeadSplat;

/// LayerNorm epsilon of the head (PyTorch's default; tools/README.md convention 11).
pub const HEAD_LN_EPS: f32 = 1e-5;

/// Returns the labels `[Xo, Yo, Zo]` (u32 classes).
pub fn head(
    b: &mut Builder,
    cfg: &Config,
    f_fused: ValueId,
    f_anc: ValueId,
    gaussians: ValueId,
    with_gaussians: bool,
    keep_logits: bool,
) -> Result<ValueId, GraphError> {
    let f_exp = b.linear("ssh.expand", f_anc, false)?;
    let f_exp = b.stage("F_exp", f_exp);
    let op = HeadSplat {
        upsample: cfg.upsample,
        sh_degree: cfg.sh_degree,
        classes: cfg.classes,
        norm_weight: b.w.values("head.norm.weight"),
        norm_bias: b.w.values("head.norm.bias"),
        eps: HEAD_LN_EPS,
        linear_weight: Arc::new(b.w.values("head.linear.weight")),
        linear_bias: b.w.values("head.linear.bias"),
        with_gaussians,
        keep_logits,
        stage_floats: if crate::ops::launch::staging() {
            crate::ops::head::STAGE_FLOATS
        } else {
            0
        },
    };
    let out = b.node("head", op, &[f_fused, gaussians, f_exp])?;
    if keep_logits {
        b.stage("V_voxel", out[2]);
        b.stage("V_gauss", out[3]);
    }
    Ok(b.stage("labels", out[0]))
}
