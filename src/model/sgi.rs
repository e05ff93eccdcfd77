//! SPEC §4.4 semantic-guided Gaussian initialisation: top-K anchors by similarity,
//! their fused features, and the Gaussians from MLP_GS.

use super::build::Builder;
use super::config::Config;
use crate::graph::{GraphError, ValueId};
use crate::ops::gather::GatherColumns;
use crate::ops::gaussian::GaussianParams;
use crate::ops::topk::TopK;

/// Returns `(P_anc [K], F_anc [K, C], Gaussians [K, 11])`.
pub fn anchors_and_gaussians(
    b: &mut Builder,
    cfg: &Config,
    f_fused: ValueId,
    m_sim: ValueId,
) -> Result<(ValueId, ValueId, ValueId), GraphError> {
    let top = b.node("sgi.topk", TopK { k: cfg.anchors }, &[m_sim])?;
    let p_anc = b.stage("P_anc", top[0]);
    let f_anc = b.add("sgi.gather", GatherColumns, &[f_fused, p_anc])?;
    let f_anc = b.stage("F_anc", f_anc);
    let h = b.linear("gs.fc1", f_anc, true)?;
    let raw = b.linear("gs.fc2", h, false)?;
    let raw = b.stage("G_raw", raw);
    let op = GaussianParams {
        grid: cfg.feature_grid,
        scale_max: cfg.scale_max,
    };
    let g = b.add("sgi.gaussians", op, &[raw, p_anc])?;
    Ok((p_anc, f_anc, b.stage("gaussians", g)))
}
