//! The kernel parameters and launches of the SGM stages: one `#[repr(C)]` struct per
//! kernel uniform (mirroring the WGSL `Params`), one builder per stage.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};

use super::{cost_words, directions, sum_words, Aggregate, Cost, LrCheck, Texture, Wta};
use crate::ops::launch::{Bind, Launch, TensorDesc};
use crate::ops::{op_err, Launches, OpError};

/// The uniform of the whole-image kernels (stereo_census.wgsl, stereo_median.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ImageParams {
    w: u32,
    h: u32,
}

/// The uniform of stereo_lrcheck.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LrCheckParams {
    w: u32,
    h: u32,
    max_diff: f32,
}

/// The uniform of stereo_texture.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TextureParams {
    w: u32,
    h: u32,
    min_contrast: u32,
}

/// The uniform of stereo_cost.wgsl: one band of rows of the cost volume.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CostParams {
    w: u32,
    d: u32,
    cost_words: u32,
    row0: u32,
    rows: u32,
}

/// The uniform of stereo_wta.wgsl: one band of rows of the path sums.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WtaParams {
    w: u32,
    d: u32,
    sum_words: u32,
    row0: u32,
    rows: u32,
    uniqueness: u32,
}

/// The uniform of stereo_aggregate.wgsl: one direction over one band, from step `t0`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AggregateParams {
    w: u32,
    d: u32,
    cost_words: u32,
    sum_words: u32,
    p1: u32,
    p2: u32,
    dx: i32,
    dy: i32,
    y0: u32,
    rows: u32,
    cost_row0: u32,
    sum_row0: u32,
    first: u32,
    has_prev: u32,
    t0: u32,
    steps: u32,
}

/// Refuses a tensor of `stage` stored in more than one part.
fn single(stage: &str, t: &TensorDesc, what: &str) -> Result<(), OpError> {
    if t.is_single() {
        Ok(())
    } else {
        op_err(format!(
            "{stage}: the {what} of shape {:?} exceeds the device's largest storage binding",
            t.shape
        ))
    }
}

/// `(W, H)` of an `[H, W, ...]` tensor.
fn size(x: &TensorDesc) -> (u32, u32) {
    (x.shape[1] as u32, x.shape[0] as u32)
}

/// The one launch of a whole-image kernel, one thread per pixel of the first input:
/// inputs `0..inputs` into output 0, the first input (`what` of `stage`) unsplit.
fn whole_image<P: Pod>(
    stage: &str,
    what: &str,
    shader: &'static str,
    params: &P,
    inputs: usize,
    ins: &[TensorDesc],
) -> Launches {
    single(stage, &ins[0], what)?;
    let (w, h) = size(&ins[0]);
    Ok(vec![Launch::new(shader, "main", params)
        .inputs(0..inputs)
        .outputs(0..1)
        .threads(w as u64 * h as u64)])
}

/// One launch per band of rows `bands` of `w` pixels: `params` of the band, `bind` its
/// bindings given the band's part.
fn per_band<P: Pod>(
    shader: &'static str,
    bands: &[Range<usize>],
    w: usize,
    params: impl Fn(&Range<usize>) -> P,
    bind: impl Fn(Launch, usize) -> Launch,
) -> Vec<Launch> {
    bands
        .iter()
        .enumerate()
        .map(|(p, rows)| {
            bind(Launch::new(shader, "main", &params(rows)), p).threads((rows.len() * w) as u64)
        })
        .collect()
}

pub(super) fn census(ins: &[TensorDesc], outs: &[TensorDesc]) -> Launches {
    let (w, h) = size(&ins[0]);
    let params = ImageParams { w, h };
    let launches = whole_image("census", "image", "stereo_census.wgsl", &params, 1, ins)?;
    single("census", &outs[0], "census")?;
    Ok(launches)
}

pub(super) fn median3(ins: &[TensorDesc]) -> Launches {
    let (w, h) = size(&ins[0]);
    let params = ImageParams { w, h };
    whole_image(
        "median3",
        "disparity",
        "stereo_median.wgsl",
        &params,
        1,
        ins,
    )
}

pub(super) fn lr_check(op: &LrCheck, ins: &[TensorDesc]) -> Launches {
    let (w, h) = size(&ins[0]);
    let params = LrCheckParams {
        w,
        h,
        max_diff: op.max_diff,
    };
    whole_image(
        "lr_check",
        "disparity",
        "stereo_lrcheck.wgsl",
        &params,
        2,
        ins,
    )
}

pub(super) fn texture(op: &Texture, ins: &[TensorDesc]) -> Launches {
    let (w, h) = size(&ins[0]);
    let params = TextureParams {
        w,
        h,
        min_contrast: op.min_contrast,
    };
    whole_image("texture", "image", "stereo_texture.wgsl", &params, 2, ins)
}

/// One launch per part (band of rows) of the cost volume.
pub(super) fn cost(op: &Cost, ins: &[TensorDesc], outs: &[TensorDesc]) -> Launches {
    single("stereo_cost", &ins[0], "left census")?;
    single("stereo_cost", &ins[1], "right census")?;
    let w = ins[0].shape[1];
    let params = |rows: &Range<usize>| CostParams {
        w: w as u32,
        d: op.disparities as u32,
        cost_words: cost_words(op.disparities) as u32,
        row0: rows.start as u32,
        rows: rows.len() as u32,
    };
    let bind = |l: Launch, p| l.inputs(0..2).bind(Bind::Output { output: 0, part: p });
    Ok(per_band(
        "stereo_cost.wgsl",
        &outs[0].parts,
        w,
        params,
        bind,
    ))
}

/// One launch per part (band of rows) of the path sums.
pub(super) fn wta(op: &Wta, ins: &[TensorDesc], outs: &[TensorDesc]) -> Launches {
    single("sgm_wta", &outs[0], "disparity")?;
    let w = ins[0].shape[1];
    let params = |rows: &Range<usize>| WtaParams {
        w: w as u32,
        d: op.disparities as u32,
        sum_words: sum_words(op.disparities) as u32,
        row0: rows.start as u32,
        rows: rows.len() as u32,
        uniqueness: op.uniqueness,
    };
    let bind = |l: Launch, p| l.bind(Bind::Input { input: 0, part: p }).outputs(0..2);
    Ok(per_band("stereo_wta.wgsl", &ins[0].parts, w, params, bind))
}

/// Rows where either volume starts a new part: the aggregation runs band by band, each
/// band inside one cost part and one sum part.
fn bands(a: &[Range<usize>], b: &[Range<usize>]) -> Vec<(Range<usize>, usize, usize)> {
    let mut cuts: Vec<usize> = a.iter().chain(b).flat_map(|r| [r.start, r.end]).collect();
    cuts.sort_unstable();
    cuts.dedup();
    let find = |parts: &[Range<usize>], row: usize| parts.iter().position(|r| r.contains(&row));
    cuts.windows(2)
        .filter_map(|c| {
            let rows = c[0]..c[1];
            Some((rows.clone(), find(a, rows.start)?, find(b, rows.start)?))
        })
        .collect()
}

/// Loop iterations one invocation may run in all: llvmpipe's gallivm stops every loop of
/// an invocation after 65535 iterations together (its loop limiter), silently, so the
/// walks are cut into launches below that, with a margin.
const LOOP_BUDGET: usize = 60_000;

/// The path walks, band by band and direction by direction, each cut into launches
/// under the loop budget.
pub(super) fn aggregate(g: &Aggregate, ins: &[TensorDesc], outs: &[TensorDesc]) -> Launches {
    single("sgm_aggregate", &outs[1], "path carry")?;
    single("sgm_aggregate", &outs[3], "path state")?;
    let (cost, sums) = (&ins[0], &outs[0]);
    let (h, w) = (cost.shape[0], cost.shape[1]);
    let bands = bands(&cost.parts, &sums.parts);
    // A step is one iteration per cost word plus the walk's own; loading and saving
    // the parked state and the carry take up to 4 D more.
    let steps = ((LOOP_BUDGET - 4 * g.disparities) / (cost_words(g.disparities) + 2)).max(1);
    let mut launches = Vec::new();
    for (k, &(dx, dy)) in directions(g.paths).iter().enumerate() {
        // Paths going down visit the bands top to bottom, paths going up bottom to top;
        // each band hands its last row's path costs to the next through a carry buffer
        // (two, alternating, so no band reads what it writes).
        let order: Vec<&(Range<usize>, usize, usize)> = if dy < 0 {
            bands.iter().rev().collect()
        } else {
            bands.iter().collect()
        };
        for (j, (rows, cp, sp)) in order.into_iter().enumerate() {
            let has_prev = match dy {
                1 => rows.start > 0,
                -1 => rows.end < h,
                _ => false,
            };
            let lines = match (dx, dy) {
                (_, 0) => rows.len(),
                (0, _) => w,
                _ => w + rows.len() - 1,
            };
            let walk = if dy == 0 { w } else { rows.len() };
            let (cin, cout) = if j % 2 == 0 { (1, 2) } else { (2, 1) };
            for t0 in (0..walk).step_by(steps) {
                let params = AggregateParams {
                    w: w as u32,
                    d: g.disparities as u32,
                    cost_words: cost_words(g.disparities) as u32,
                    sum_words: sum_words(g.disparities) as u32,
                    p1: g.p1,
                    p2: g.p2,
                    dx,
                    dy,
                    y0: rows.start as u32,
                    rows: rows.len() as u32,
                    cost_row0: cost.parts[*cp].start as u32,
                    sum_row0: sums.parts[*sp].start as u32,
                    first: (k == 0) as u32,
                    has_prev: has_prev as u32,
                    t0: t0 as u32,
                    steps: steps as u32,
                };
                let entry = if dy == 0 { "rows" } else { "lines" };
                launches.push(
                    Launch::new("stereo_aggregate.wgsl", entry, &params)
                        .bind(Bind::Input {
                            input: 0,
                            part: *cp,
                        })
                        .bind(Bind::Output {
                            output: 0,
                            part: *sp,
                        })
                        .bind(Bind::Output {
                            output: cin,
                            part: 0,
                        })
                        .bind(Bind::Output {
                            output: cout,
                            part: 0,
                        })
                        .bind(Bind::Output { output: 3, part: 0 })
                        .threads(lines as u64),
                );
            }
        }
    }
    Ok(launches)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_follow_both_splits() {
        let b = bands(&[0..5, 5..10], &[0..3, 3..6, 6..10]);
        let rows: Vec<_> = b.iter().map(|(r, a, s)| (r.clone(), *a, *s)).collect();
        assert_eq!(
            rows,
            vec![(0..3, 0, 0), (3..5, 0, 1), (5..6, 1, 1), (6..10, 1, 2)]
        );
    }
}
