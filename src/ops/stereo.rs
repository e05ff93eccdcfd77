//! Semi-global matching (Hirschmüller, PAMI 2008), the stages of a rectified stereo pair
//! to a left disparity map: census transform, Hamming matching cost, path aggregation,
//! winner-take-all with sub-pixel refinement, left-right check and a 3x3 median.
//!
//! Every stage is integer arithmetic up to the winner-take-all, so the GPU kernels and
//! the CPU references here agree bit for bit; the sub-pixel fit is one f32 division.
//!
//! Layouts (rows first, so the big volumes split into row bands under the binding
//! limit): images `[H, W]` u32 packed `r | g << 8 | b << 16`; census `[H, W, 2]` u32
//! (62 bits of a 9x7 window); costs `[H, W, ceil(D/4)]` u32, four u8 costs a word,
//! disparity d in byte `d % 4` of word `d / 4`; path sums `[H, W, ceil(D/2)]` u32, two
//! u16 sums a word; disparities `[H, W]` f32, -1 where invalid.

use std::ops::Range;

use super::launch::{Bind, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// The most disparities a matcher handles (the aggregation keeps one path cost per
/// disparity in registers).
pub const MAX_DISPARITIES: usize = 256;
/// Matching cost of a disparity whose right pixel falls left of the image: one more
/// than the largest census distance (62), so any real match beats it.
pub const INVALID_COST: u32 = 63;
/// Census window: 9 wide, 7 high (62 comparisons, two u32 words).
pub const CENSUS_RADIUS: (i32, i32) = (4, 3);

/// Aggregation directions `(dx, dy)`: the previous pixel of a path is `(x - dx, y - dy)`.
pub fn directions(paths: usize) -> &'static [(i32, i32)] {
    const EIGHT: [(i32, i32); 8] = [
        (1, 0),
        (-1, 0),
        (0, 1),
        (0, -1),
        (1, 1),
        (-1, 1),
        (1, -1),
        (-1, -1),
    ];
    &EIGHT[..paths.min(8)]
}

/// u32 words per pixel of the cost volume.
pub fn cost_words(disparities: usize) -> usize {
    disparities.div_ceil(4)
}

/// u32 words per pixel of the path-sum volume.
pub fn sum_words(disparities: usize) -> usize {
    disparities.div_ceil(2)
}

/// Path aggregation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aggregate {
    pub disparities: usize,
    /// Penalty for a disparity change of 1 between neighbours along a path.
    pub p1: u32,
    /// Penalty for a larger change.
    pub p2: u32,
    /// 4 (horizontal and vertical) or 8 (and the diagonals).
    pub paths: usize,
}

impl Aggregate {
    pub fn check(&self) -> Result<(), OpError> {
        if self.paths != 4 && self.paths != 8 {
            return op_err(format!("SGM takes 4 or 8 paths, got {}", self.paths));
        }
        if self.p1 == 0 || self.p1 >= self.p2 {
            return op_err(format!(
                "SGM penalties need 0 < P1 < P2, got P1 = {} and P2 = {}",
                self.p1, self.p2
            ));
        }
        // Each path cost is at most INVALID_COST + P2; their sum must fit a u16.
        if self.paths as u64 * (INVALID_COST + self.p2) as u64 > u16::MAX as u64 {
            return op_err(format!(
                "SGM penalty P2 = {} is too large for {} paths (sums are 16-bit)",
                self.p2, self.paths
            ));
        }
        Ok(())
    }
}

/// The SGM stages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StereoOp {
    /// Packed RGB image -> census bits of its luminance.
    Census,
    /// (left census, right census) -> u8 Hamming costs for disparities `0..D`.
    Cost { disparities: usize },
    /// Costs -> the sum over paths of the path costs (plus scratch: two carry rows and
    /// the parked path costs of every line).
    Aggregate(Aggregate),
    /// Path sums -> left disparity (f32, sub-pixel; -1 where not unique) and right
    /// disparity (u32). `uniqueness` (percent): the best sum must beat every sum at
    /// least two disparities away from it by this margin (OpenCV's uniquenessRatio).
    Wta { disparities: usize, uniqueness: u32 },
    /// (left, right disparity) -> the left disparity where its rounded value and the
    /// right disparity it points at differ by at most `max_diff`, else -1.
    LrCheck { max_diff: f32 },
    /// (image, disparity) -> the disparity where the image has texture, else -1: the
    /// mean absolute luminance difference between a pixel and its 62 census-window
    /// neighbours must reach `min_contrast` grey levels (flat sky and walls match
    /// anything, and their disparities are noise).
    Texture { min_contrast: u32 },
    /// 3x3 median of the valid disparities around each valid pixel.
    Median3,
}

fn check_disparities(d: usize) -> Result<(), OpError> {
    if !(2..=MAX_DISPARITIES).contains(&d) {
        return op_err(format!(
            "SGM disparity range must be 2..={MAX_DISPARITIES}, got {d}"
        ));
    }
    Ok(())
}

impl StereoOp {
    pub fn name(&self) -> &'static str {
        match self {
            StereoOp::Census => "census",
            StereoOp::Cost { .. } => "stereo_cost",
            StereoOp::Aggregate(_) => "sgm_aggregate",
            StereoOp::Wta { .. } => "sgm_wta",
            StereoOp::LrCheck { .. } => "lr_check",
            StereoOp::Texture { .. } => "texture",
            StereoOp::Median3 => "median3",
        }
    }

    pub fn inputs(&self) -> usize {
        match self {
            StereoOp::Cost { .. } | StereoOp::LrCheck { .. } | StereoOp::Texture { .. } => 2,
            _ => 1,
        }
    }

    pub fn infer(&self, ins: &[(&[usize], DType)]) -> Result<Vec<(Vec<usize>, DType)>, OpError> {
        let want = |i: usize, rank: usize, last: Option<usize>, dtype: DType| {
            let (s, t) = ins[i];
            if s.len() != rank || t != dtype || last.is_some_and(|l| s[rank - 1] != l) {
                return op_err(format!(
                    "{}: input {i} must be {dtype:?} of rank {rank}{}, got {t:?} {s:?}",
                    self.name(),
                    last.map(|l| format!(" with last axis {l}"))
                        .unwrap_or_default()
                ));
            }
            Ok((s[0], s[1]))
        };
        match *self {
            StereoOp::Census => {
                let (h, w) = want(0, 2, None, DType::U32)?;
                Ok(vec![(vec![h, w, 2], DType::U32)])
            }
            StereoOp::Cost { disparities } => {
                check_disparities(disparities)?;
                let a = want(0, 3, Some(2), DType::U32)?;
                let b = want(1, 3, Some(2), DType::U32)?;
                if a != b {
                    return op_err(format!("stereo_cost: left is {a:?}, right is {b:?}"));
                }
                Ok(vec![(vec![a.0, a.1, cost_words(disparities)], DType::U32)])
            }
            StereoOp::Aggregate(g) => {
                check_disparities(g.disparities)?;
                g.check()?;
                let (h, w) = want(0, 3, Some(cost_words(g.disparities)), DType::U32)?;
                let carry = (vec![w, g.disparities], DType::U32);
                Ok(vec![
                    (vec![h, w, sum_words(g.disparities)], DType::U32),
                    carry.clone(),
                    carry,
                    (vec![w + h, g.disparities], DType::U32),
                ])
            }
            StereoOp::Wta {
                disparities,
                uniqueness,
            } => {
                check_disparities(disparities)?;
                if uniqueness >= 100 {
                    return op_err(format!("uniqueness must be below 100 %, got {uniqueness}"));
                }
                let (h, w) = want(0, 3, Some(sum_words(disparities)), DType::U32)?;
                Ok(vec![(vec![h, w], DType::F32), (vec![h, w], DType::U32)])
            }
            StereoOp::LrCheck { .. } => {
                let a = want(0, 2, None, DType::F32)?;
                let b = want(1, 2, None, DType::U32)?;
                if a != b {
                    return op_err(format!("lr_check: left is {a:?}, right is {b:?}"));
                }
                Ok(vec![(vec![a.0, a.1], DType::F32)])
            }
            StereoOp::Texture { .. } => {
                let a = want(0, 2, None, DType::U32)?;
                let b = want(1, 2, None, DType::F32)?;
                if a != b {
                    return op_err(format!("texture: image is {a:?}, disparity {b:?}"));
                }
                Ok(vec![(vec![a.0, a.1], DType::F32)])
            }
            StereoOp::Median3 => {
                let (h, w) = want(0, 2, None, DType::F32)?;
                Ok(vec![(vec![h, w], DType::F32)])
            }
        }
    }

    /// The CPU reference of the stage.
    pub fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        match *self {
            StereoOp::Census => vec![census_cpu(ins[0])],
            StereoOp::Cost { disparities } => vec![cost_cpu(ins[0], ins[1], disparities)],
            StereoOp::Aggregate(g) => {
                let (h, w) = (ins[0].shape[0], ins[0].shape[1]);
                let carry = HostTensor::zeros(&[w, g.disparities], DType::U32);
                let state = HostTensor::zeros(&[w + h, g.disparities], DType::U32);
                vec![aggregate_cpu(ins[0], &g), carry.clone(), carry, state]
            }
            StereoOp::Wta {
                disparities,
                uniqueness,
            } => {
                let (l, r) = wta_cpu(ins[0], disparities, uniqueness);
                vec![l, r]
            }
            StereoOp::LrCheck { max_diff } => vec![lr_check_cpu(ins[0], ins[1], max_diff)],
            StereoOp::Texture { min_contrast } => {
                vec![texture_cpu(ins[0], ins[1], min_contrast)]
            }
            StereoOp::Median3 => vec![median3_cpu(ins[0])],
        }
    }

    pub fn launches(
        &self,
        ins: &[TensorDesc],
        outs: &[TensorDesc],
    ) -> Result<Vec<Launch>, OpError> {
        let single = |t: &TensorDesc, what: &str| {
            if t.is_single() {
                Ok(())
            } else {
                op_err(format!(
                    "{}: the {what} of shape {:?} exceeds the device's largest storage binding",
                    self.name(),
                    t.shape
                ))
            }
        };
        let (h, w) = (ins[0].shape[0], ins[0].shape[1]);
        match *self {
            StereoOp::Census => {
                single(&ins[0], "image")?;
                single(&outs[0], "census")?;
                Ok(vec![Launch::new(
                    "stereo_census.wgsl",
                    "main",
                    &[w as u32, h as u32],
                )
                .bind(Bind::Input { input: 0, part: 0 })
                .bind(Bind::Output { output: 0, part: 0 })
                .threads((w * h) as u64)])
            }
            StereoOp::Cost { disparities } => {
                single(&ins[0], "left census")?;
                single(&ins[1], "right census")?;
                let dw = cost_words(disparities);
                Ok(outs[0]
                    .parts
                    .iter()
                    .enumerate()
                    .map(|(p, rows)| {
                        Launch::new(
                            "stereo_cost.wgsl",
                            "main",
                            &[
                                w as u32,
                                disparities as u32,
                                dw as u32,
                                rows.start as u32,
                                rows.len() as u32,
                            ],
                        )
                        .bind(Bind::Input { input: 0, part: 0 })
                        .bind(Bind::Input { input: 1, part: 0 })
                        .bind(Bind::Output { output: 0, part: p })
                        .threads((rows.len() * w) as u64)
                    })
                    .collect())
            }
            StereoOp::Aggregate(g) => {
                single(&outs[1], "path carry")?;
                single(&outs[3], "path state")?;
                Ok(aggregate_launches(&g, &ins[0], &outs[0]))
            }
            StereoOp::Wta {
                disparities,
                uniqueness,
            } => {
                single(&outs[0], "disparity")?;
                Ok(ins[0]
                    .parts
                    .iter()
                    .enumerate()
                    .map(|(p, rows)| {
                        Launch::new(
                            "stereo_wta.wgsl",
                            "main",
                            &[
                                w as u32,
                                disparities as u32,
                                sum_words(disparities) as u32,
                                rows.start as u32,
                                rows.len() as u32,
                                uniqueness,
                            ],
                        )
                        .bind(Bind::Input { input: 0, part: p })
                        .bind(Bind::Output { output: 0, part: 0 })
                        .bind(Bind::Output { output: 1, part: 0 })
                        .threads((rows.len() * w) as u64)
                    })
                    .collect())
            }
            StereoOp::LrCheck { max_diff } => {
                single(&ins[0], "disparity")?;
                Ok(vec![Launch::new(
                    "stereo_lrcheck.wgsl",
                    "main",
                    &[w as u32, h as u32, max_diff.to_bits()],
                )
                .bind(Bind::Input { input: 0, part: 0 })
                .bind(Bind::Input { input: 1, part: 0 })
                .bind(Bind::Output { output: 0, part: 0 })
                .threads((w * h) as u64)])
            }
            StereoOp::Texture { min_contrast } => {
                single(&ins[0], "image")?;
                Ok(vec![Launch::new(
                    "stereo_texture.wgsl",
                    "main",
                    &[w as u32, h as u32, min_contrast],
                )
                .bind(Bind::Input { input: 0, part: 0 })
                .bind(Bind::Input { input: 1, part: 0 })
                .bind(Bind::Output { output: 0, part: 0 })
                .threads((w * h) as u64)])
            }
            StereoOp::Median3 => {
                single(&ins[0], "disparity")?;
                Ok(vec![Launch::new(
                    "stereo_median.wgsl",
                    "main",
                    &[w as u32, h as u32],
                )
                .bind(Bind::Input { input: 0, part: 0 })
                .bind(Bind::Output { output: 0, part: 0 })
                .threads((w * h) as u64)])
            }
        }
    }

    /// Operations of one run, counted as cost-volume cell updates (one per pixel and
    /// disparity and path), for rough throughput figures.
    pub fn work(&self, outs: &[&[usize]]) -> u64 {
        let px = (outs[0][0] * outs[0][1]) as u64;
        match *self {
            StereoOp::Cost { disparities } => px * disparities as u64,
            StereoOp::Aggregate(g) => px * (g.disparities * g.paths) as u64,
            StereoOp::Wta { disparities, .. } => 2 * px * disparities as u64,
            StereoOp::Census | StereoOp::Texture { .. } => px * 62,
            _ => px * 9,
        }
    }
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

fn aggregate_launches(g: &Aggregate, cost: &TensorDesc, sums: &TensorDesc) -> Vec<Launch> {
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
                let params = [
                    w as u32,
                    g.disparities as u32,
                    cost_words(g.disparities) as u32,
                    sum_words(g.disparities) as u32,
                    g.p1,
                    g.p2,
                    dx as u32,
                    dy as u32,
                    rows.start as u32,
                    rows.len() as u32,
                    cost.parts[*cp].start as u32,
                    sums.parts[*sp].start as u32,
                    (k == 0) as u32,
                    has_prev as u32,
                    t0 as u32,
                    steps as u32,
                ];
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
    launches
}

/// Luminance of a packed RGB pixel, 0..=255 (BT.601 weights in 8-bit fixed point).
pub fn gray(p: u32) -> u32 {
    (77 * (p & 255) + 150 * ((p >> 8) & 255) + 29 * ((p >> 16) & 255) + 128) >> 8
}

/// The luminance of an image with clamped (border-replicating) reads.
struct GrayImage {
    w: usize,
    h: usize,
    g: Vec<u32>,
}

impl GrayImage {
    fn new(img: &HostTensor) -> Self {
        Self {
            w: img.shape[1],
            h: img.shape[0],
            g: img.as_u32().iter().map(|&p| gray(p)).collect(),
        }
    }
    fn at(&self, x: i64, y: i64) -> u32 {
        let y = y.clamp(0, self.h as i64 - 1) as usize;
        self.g[y * self.w + x.clamp(0, self.w as i64 - 1) as usize]
    }
}

pub fn census_cpu(img: &HostTensor) -> HostTensor {
    let (h, w) = (img.shape[0], img.shape[1]);
    let gi = GrayImage::new(img);
    let at = |x: i64, y: i64| gi.at(x, y);
    let (rx, ry) = CENSUS_RADIUS;
    let mut out = vec![0u32; h * w * 2];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let c = at(x, y);
            let mut k = 0;
            let o = (y as usize * w + x as usize) * 2;
            for dy in -ry..=ry {
                for dx in -rx..=rx {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    if at(x + dx as i64, y + dy as i64) < c {
                        out[o + k / 32] |= 1 << (k % 32);
                    }
                    k += 1;
                }
            }
        }
    }
    HostTensor::u32(&[h, w, 2], out)
}

pub fn cost_cpu(left: &HostTensor, right: &HostTensor, disparities: usize) -> HostTensor {
    let (h, w) = (left.shape[0], left.shape[1]);
    let (l, r) = (left.as_u32(), right.as_u32());
    let dw = cost_words(disparities);
    let mut out = vec![0u32; h * w * dw];
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            for d in 0..disparities {
                let c = if x < d {
                    INVALID_COST
                } else {
                    let q = p - d;
                    (l[2 * p] ^ r[2 * q]).count_ones() + (l[2 * p + 1] ^ r[2 * q + 1]).count_ones()
                };
                out[p * dw + d / 4] |= c << (8 * (d % 4));
            }
        }
    }
    HostTensor::u32(&[h, w, dw], out)
}

/// Unpacks the u8 costs of one pixel.
fn pixel_costs(cost: &[u32], p: usize, disparities: usize) -> impl Iterator<Item = u32> + '_ {
    let dw = cost_words(disparities);
    (0..disparities).map(move |d| (cost[p * dw + d / 4] >> (8 * (d % 4))) & 255)
}

/// The recursion of SGM along each path, pixel by pixel over the whole image:
/// `L(p, d) = C(p, d) + min(L(q, d), L(q, d±1) + P1, min_k L(q, k) + P2) - min_k L(q, k)`
/// with `q = p - r`, and `L(p, d) = C(p, d)` where `q` falls outside the image.
pub fn aggregate_cpu(cost: &HostTensor, g: &Aggregate) -> HostTensor {
    let (h, w) = (cost.shape[0], cost.shape[1]);
    let nd = g.disparities;
    let c = cost.as_u32();
    let mut sums = vec![0u32; h * w * nd];
    // Path costs of the previous row and of the current one, [W][D].
    let mut prev = vec![0u32; w * nd];
    let mut cur = vec![0u32; w * nd];
    for &(dx, dy) in directions(g.paths) {
        let ys: Vec<usize> = if dy < 0 {
            (0..h).rev().collect()
        } else {
            (0..h).collect()
        };
        let xs: Vec<usize> = if dx < 0 {
            (0..w).rev().collect()
        } else {
            (0..w).collect()
        };
        for &y in &ys {
            for &x in &xs {
                let (qx, qy) = (x as i64 - dx as i64, y as i64 - dy as i64);
                let inside = qx >= 0 && qx < w as i64 && qy >= 0 && qy < h as i64;
                let costs: Vec<u32> = pixel_costs(c, y * w + x, nd).collect();
                let out = x * nd;
                if !inside {
                    cur[out..out + nd].copy_from_slice(&costs);
                } else {
                    let q = qx as usize * nd;
                    let lq: Vec<u32> = if dy == 0 {
                        cur[q..q + nd].to_vec()
                    } else {
                        prev[q..q + nd].to_vec()
                    };
                    let m = *lq.iter().min().unwrap();
                    for d in 0..nd {
                        let mut best = lq[d].min(m + g.p2);
                        if d > 0 {
                            best = best.min(lq[d - 1] + g.p1);
                        }
                        if d + 1 < nd {
                            best = best.min(lq[d + 1] + g.p1);
                        }
                        cur[out + d] = costs[d] + best - m;
                    }
                }
                for d in 0..nd {
                    sums[(y * w + x) * nd + d] += cur[out + d];
                }
            }
            std::mem::swap(&mut prev, &mut cur);
        }
    }
    let sw = sum_words(nd);
    let mut packed = vec![0u32; h * w * sw];
    for p in 0..h * w {
        for d in 0..nd {
            packed[p * sw + d / 2] |= sums[p * nd + d] << (16 * (d % 2));
        }
    }
    HostTensor::u32(&[h, w, sw], packed)
}

fn pixel_sum(sums: &[u32], p: usize, d: usize, sw: usize) -> u32 {
    (sums[p * sw + d / 2] >> (16 * (d % 2))) & 0xffff
}

/// Winner-take-all: the disparity of least path sum (ties to the smaller), refined by
/// a parabola through it and its neighbours, or -1 when a sum two or more disparities
/// away is within `uniqueness` percent of it; the right image's disparity from the
/// same sums, `argmin_d S(x + d, y, d)`.
pub fn wta_cpu(sums: &HostTensor, disparities: usize, uniqueness: u32) -> (HostTensor, HostTensor) {
    let (h, w) = (sums.shape[0], sums.shape[1]);
    let s = sums.as_u32();
    let sw = sum_words(disparities);
    let mut left = vec![0f32; h * w];
    let mut right = vec![0u32; h * w];
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            let mut best = 0;
            let mut best_s = u32::MAX;
            for d in 0..disparities {
                let v = pixel_sum(s, p, d, sw);
                if v < best_s {
                    best_s = v;
                    best = d;
                }
            }
            let mut second = u32::MAX;
            for d in 0..disparities {
                if d + 1 < best || d > best + 1 {
                    second = second.min(pixel_sum(s, p, d, sw));
                }
            }
            let unique = second as u64 * (100 - uniqueness) as u64 >= best_s as u64 * 100;
            let mut disp = best as f32;
            if !unique {
                disp = -1.0;
            } else if best > 0 && best + 1 < disparities {
                let a = pixel_sum(s, p, best - 1, sw) as i32;
                let c = pixel_sum(s, p, best + 1, sw) as i32;
                let den = a + c - 2 * best_s as i32;
                if den > 0 {
                    disp += (a - c) as f32 / (2 * den) as f32;
                }
            }
            left[p] = disp;
            let mut rbest = 0;
            let mut rbest_s = u32::MAX;
            for d in 0..disparities.min(w - x) {
                let v = pixel_sum(s, p + d, d, sw);
                if v < rbest_s {
                    rbest_s = v;
                    rbest = d as u32;
                }
            }
            right[p] = rbest;
        }
    }
    (
        HostTensor::f32(&[h, w], left),
        HostTensor::u32(&[h, w], right),
    )
}

pub fn lr_check_cpu(left: &HostTensor, right: &HostTensor, max_diff: f32) -> HostTensor {
    let (h, w) = (left.shape[0], left.shape[1]);
    let (l, r) = (left.as_f32(), right.as_u32());
    let mut out = vec![-1f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let d = l[y * w + x];
            if d < 0.0 {
                continue;
            }
            let xr = x as i64 - (d + 0.5).floor() as i64;
            let di = (d + 0.5).floor();
            if xr >= 0 && (di - r[y * w + xr as usize] as f32).abs() <= max_diff {
                out[y * w + x] = d;
            }
        }
    }
    HostTensor::f32(&[h, w], out)
}

pub fn texture_cpu(img: &HostTensor, disp: &HostTensor, min_contrast: u32) -> HostTensor {
    let (h, w) = (img.shape[0], img.shape[1]);
    let gi = GrayImage::new(img);
    let at = |x: i64, y: i64| gi.at(x, y);
    let (rx, ry) = CENSUS_RADIUS;
    let d = disp.as_f32();
    let mut out = d.to_vec();
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let c = at(x, y);
            let mut sum = 0;
            for dy in -ry..=ry {
                for dx in -rx..=rx {
                    sum += at(x + dx as i64, y + dy as i64).abs_diff(c);
                }
            }
            if sum < min_contrast * 62 {
                out[y as usize * w + x as usize] = -1.0;
            }
        }
    }
    HostTensor::f32(&[h, w], out)
}

pub fn median3_cpu(disp: &HostTensor) -> HostTensor {
    let (h, w) = (disp.shape[0], disp.shape[1]);
    let d = disp.as_f32();
    let mut out = vec![-1f32; h * w];
    for y in 0..h {
        for x in 0..w {
            if d[y * w + x] < 0.0 {
                continue;
            }
            let mut v = Vec::with_capacity(9);
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let e = d[yy * w + xx];
                    if e >= 0.0 {
                        v.push(e);
                    }
                }
            }
            v.sort_by(f32::total_cmp);
            out[y * w + x] = v[(v.len() - 1) / 2];
        }
    }
    HostTensor::f32(&[h, w], out)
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

    #[test]
    fn census_of_a_step_edge() {
        // Left half dark, right half bright: the centre pixel just right of the edge sees
        // its left neighbours darker (bit set), all others not.
        let (h, w) = (7, 10);
        let px: Vec<u32> = (0..h * w)
            .map(|i| if i % w < 5 { 0 } else { 0x00ff_ffff })
            .collect();
        let c = census_cpu(&HostTensor::u32(&[h, w], px));
        let bits = &c.as_u32()[(3 * w + 5) * 2..(3 * w + 5) * 2 + 2];
        // Window columns dx = -4..-1 (4 of 9 per row) are dark: 7 rows x 4 = 28 bits.
        assert_eq!(bits[0].count_ones() + bits[1].count_ones(), 28);
    }
}
