//! Top-K selection on the GPU (SPEC §4.4 anchors): the K highest scores by descending
//! score, ties to the lower flat index — deterministic, and without copying the score
//! volume to the host.
//!
//! Scores map to 32-bit keys that sort ascending in the wanted order. A 4-pass radix
//! select (8 bits a pass, integer histograms — exact whatever the atomic order) finds
//! the K-th key T and how many keys equal to T to take. Chunks then count, a single
//! thread scans, and chunks scatter the keys below T and the first ties (by index) into
//! K slots; finally each selected element's rank among the K gives its place.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

/// Elements per chunk of the count / scatter passes.
pub const CHUNK: usize = 256;

/// Key that sorts ascending for descending scores (-0 and +0 are one key).
pub fn score_key(s: f32) -> u32 {
    let b = if s == 0.0 { 0 } else { s.to_bits() };
    if b >> 31 == 1 {
        b
    } else {
        b ^ 0x7fff_ffff
    }
}

/// The indices of the K highest scores of an f32 tensor of any shape (flat indices).
#[derive(Clone, Copy, Debug)]
pub struct TopK {
    pub k: usize,
}

/// The uniform of every topk.wgsl pass: scores, K, chunks, the radix pass's shift.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    k: u32,
    chunks: u32,
    shift: u32,
}

impl OpKernel for TopK {
    fn name(&self) -> &'static str {
        "topk"
    }

    /// Outputs: indices `[K]` (u32), histogram scratch `[256]`, work scratch.
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let n: usize = ins[0].0.iter().product();
        if self.k == 0 || self.k > n {
            return op_err(format!("top-{} of {n} scores", self.k));
        }
        let shapes = [vec![self.k], vec![256], vec![work_len(n, self.k)]];
        Ok(shapes.into_iter().map(|s| (s, DType::U32)).collect())
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let s = ins[0].as_f32();
        let mut order: Vec<u32> = (0..s.len() as u32).collect();
        order.sort_by_key(|&i| (score_key(s[i as usize]), i));
        order.truncate(self.k);
        let n = s.len();
        vec![
            HostTensor::u32(&[self.k], order),
            HostTensor::zeros(&[256], DType::U32),
            HostTensor::zeros(&[work_len(n, self.k)], DType::U32),
        ]
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let n = ins[0].numel();
        let chunks = n.div_ceil(CHUNK);
        let params = |shift: u32| Params {
            n: n as u32,
            k: self.k as u32,
            chunks: chunks as u32,
            shift,
        };
        let launch = |entry: &'static str, shift: u32, threads: usize| {
            Launch::new("topk.wgsl", entry, &params(shift))
                .inputs(0..1)
                .outputs(0..3)
                .threads(threads as u64)
        };
        let mut out = vec![launch("init", 0, 1)];
        for shift in [24u32, 16, 8, 0] {
            out.push(launch("clear_histogram", shift, 256));
            out.push(launch("histogram", shift, n));
            out.push(launch("pick", shift, 1));
        }
        out.push(launch("count", 0, chunks));
        out.push(launch("scan", 0, 1));
        out.push(launch("scatter", 0, chunks));
        out.push(launch("rank", 0, self.k));
        Ok(out)
    }
}

/// Work scratch: state (4) | less and tie counts per chunk | their offsets | K selected.
fn work_len(n: usize, k: usize) -> usize {
    4 + 4 * n.div_ceil(CHUNK) + k
}
