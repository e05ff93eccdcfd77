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
//!
//! Each stage is its own op type (`Census`, `Cost`, `Aggregate`, `Wta`, `LrCheck`,
//! `Texture`, `Median3`); their CPU references live in `reference`, their kernel
//! parameters and launches in `launches`. The stages check their own tensors: the
//! volumes may split into row bands, the images and disparity maps may not.

mod launches;
pub mod reference;

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};
pub use reference::gray;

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

/// Path aggregation, an op: costs -> the sum over paths of the SGM path costs.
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

fn check_disparities(d: usize) -> Result<(), OpError> {
    if !(2..=MAX_DISPARITIES).contains(&d) {
        return op_err(format!(
            "SGM disparity range must be 2..={MAX_DISPARITIES}, got {d}"
        ));
    }
    Ok(())
}

/// `(H, W)` of input `i` of stage `name`, which must be `dtype` of rank `rank` (and,
/// given, last axis `last`).
fn input(
    name: &str,
    ins: &[InputMeta],
    i: usize,
    rank: usize,
    last: Option<usize>,
    dtype: DType,
) -> Result<(usize, usize), OpError> {
    let (s, t) = ins[i];
    if s.len() != rank || t != dtype || last.is_some_and(|l| s[rank - 1] != l) {
        return op_err(format!(
            "{name}: input {i} must be {dtype:?} of rank {rank}{}, got {t:?} {s:?}",
            last.map(|l| format!(" with last axis {l}"))
                .unwrap_or_default()
        ));
    }
    Ok((s[0], s[1]))
}

/// Pixels of the first output `[H, W, ...]`.
fn pixels(outs: &[&[usize]]) -> u64 {
    (outs[0][0] * outs[0][1]) as u64
}

/// The parts of the stereo ops' trait every stage shares: two or one inputs whose
/// dtypes the stage checks itself, and its own checks of split tensors.
macro_rules! stage {
    ($name:literal, $arity:literal) => {
        fn name(&self) -> &'static str {
            $name
        }
        fn arity(&self) -> usize {
            $arity
        }
        fn input_dtype(&self, _i: usize) -> InputDtype {
            InputDtype::Own
        }
        fn splits(&self) -> bool {
            true
        }
    };
}

/// Packed RGB image -> census bits of its luminance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Census;

impl OpKernel for Census {
    stage!("census", 1);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (h, w) = input(self.name(), ins, 0, 2, None, DType::U32)?;
        Ok(vec![(vec![h, w, 2], DType::U32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![reference::census(ins[0])]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::census(ins, outs)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * 62
    }
}

/// (left census, right census) -> u8 Hamming costs for disparities `0..D`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cost {
    pub disparities: usize,
}

impl OpKernel for Cost {
    stage!("stereo_cost", 2);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        check_disparities(self.disparities)?;
        let a = input(self.name(), ins, 0, 3, Some(2), DType::U32)?;
        let b = input(self.name(), ins, 1, 3, Some(2), DType::U32)?;
        if a != b {
            return op_err(format!("stereo_cost: left is {a:?}, right is {b:?}"));
        }
        Ok(vec![(
            vec![a.0, a.1, cost_words(self.disparities)],
            DType::U32,
        )])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![reference::cost(ins[0], ins[1], self.disparities)]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::cost(self, ins, outs)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * self.disparities as u64
    }
}

/// Costs -> the sum over paths of the path costs (plus scratch: two carry rows and
/// the parked path costs of every line).
impl OpKernel for Aggregate {
    stage!("sgm_aggregate", 1);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        check_disparities(self.disparities)?;
        self.check()?;
        let last = Some(cost_words(self.disparities));
        let (h, w) = input(self.name(), ins, 0, 3, last, DType::U32)?;
        let carry = (vec![w, self.disparities], DType::U32);
        Ok(vec![
            (vec![h, w, sum_words(self.disparities)], DType::U32),
            carry.clone(),
            carry,
            (vec![w + h, self.disparities], DType::U32),
        ])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let (h, w) = (ins[0].shape[0], ins[0].shape[1]);
        let carry = HostTensor::zeros(&[w, self.disparities], DType::U32);
        let state = HostTensor::zeros(&[w + h, self.disparities], DType::U32);
        vec![
            reference::aggregate(ins[0], self),
            carry.clone(),
            carry,
            state,
        ]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::aggregate(self, ins, outs)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * (self.disparities * self.paths) as u64
    }
}

/// Path sums -> left disparity (f32, sub-pixel; -1 where not unique) and right
/// disparity (u32). `uniqueness` (percent): the best sum must beat every sum at
/// least two disparities away from it by this margin (OpenCV's uniquenessRatio).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wta {
    pub disparities: usize,
    pub uniqueness: u32,
}

impl OpKernel for Wta {
    stage!("sgm_wta", 1);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        check_disparities(self.disparities)?;
        if self.uniqueness >= 100 {
            return op_err(format!(
                "uniqueness must be below 100 %, got {}",
                self.uniqueness
            ));
        }
        let last = Some(sum_words(self.disparities));
        let (h, w) = input(self.name(), ins, 0, 3, last, DType::U32)?;
        Ok(vec![(vec![h, w], DType::F32), (vec![h, w], DType::U32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let (l, r) = reference::wta(ins[0], self.disparities, self.uniqueness);
        vec![l, r]
    }
    fn launches(&self, ins: &[TensorDesc], outs: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::wta(self, ins, outs)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        2 * pixels(outs) * self.disparities as u64
    }
}

/// (left, right disparity) -> the left disparity where its rounded value and the
/// right disparity it points at differ by at most `max_diff`, else -1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LrCheck {
    pub max_diff: f32,
}

impl OpKernel for LrCheck {
    stage!("lr_check", 2);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let a = input(self.name(), ins, 0, 2, None, DType::F32)?;
        let b = input(self.name(), ins, 1, 2, None, DType::U32)?;
        if a != b {
            return op_err(format!("lr_check: left is {a:?}, right is {b:?}"));
        }
        Ok(vec![(vec![a.0, a.1], DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![reference::lr_check(ins[0], ins[1], self.max_diff)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::lr_check(self, ins)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * 9
    }
}

/// (image, disparity) -> the disparity where the image has texture, else -1: the
/// mean absolute luminance difference between a pixel and its 62 census-window
/// neighbours must reach `min_contrast` grey levels (flat sky and walls match
/// anything, and their disparities are noise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Texture {
    pub min_contrast: u32,
}

impl OpKernel for Texture {
    stage!("texture", 2);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let a = input(self.name(), ins, 0, 2, None, DType::U32)?;
        let b = input(self.name(), ins, 1, 2, None, DType::F32)?;
        if a != b {
            return op_err(format!("texture: image is {a:?}, disparity {b:?}"));
        }
        Ok(vec![(vec![a.0, a.1], DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![reference::texture(ins[0], ins[1], self.min_contrast)]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::texture(self, ins)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * 62
    }
}

/// 3x3 median of the valid disparities around each valid pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Median3;

impl OpKernel for Median3 {
    stage!("median3", 1);
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (h, w) = input(self.name(), ins, 0, 2, None, DType::F32)?;
        Ok(vec![(vec![h, w], DType::F32)])
    }
    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        vec![reference::median3(ins[0])]
    }
    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        launches::median3(ins)
    }
    fn flops(&self, _ins: &[&[usize]], outs: &[&[usize]]) -> u64 {
        pixels(outs) * 9
    }
}
