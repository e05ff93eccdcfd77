//! Top-K selection on the GPU (SPEC §4.4 anchors): the K highest scores by descending
//! score, ties to the lower flat index — deterministic, and without copying the score
//! volume to the host.
//!
//! Scores map to 32-bit keys that sort ascending in the wanted order. A 4-pass radix
//! select (8 bits a pass, integer histograms — exact whatever the atomic order) finds
//! the K-th key T and how many keys equal to T to take. Chunks then count, a single
//! thread scans, and chunks scatter the keys below T and the first ties (by index) into
//! K slots; finally each selected element's rank among the K gives its place.

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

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

#[derive(Clone, Copy, Debug)]
pub struct TopK {
    pub k: usize,
}

impl TopK {
    /// Outputs: indices `[K]` (u32), histogram scratch `[256]`, work scratch.
    pub fn shapes(&self, scores: &[usize]) -> Result<Vec<Vec<usize>>, OpError> {
        let n: usize = scores.iter().product();
        if self.k == 0 || self.k > n {
            return op_err(format!("top-{} of {n} scores", self.k));
        }
        Ok(vec![vec![self.k], vec![256], vec![work_len(n, self.k)]])
    }

    pub fn cpu(&self, scores: &HostTensor) -> Vec<HostTensor> {
        let s = scores.as_f32();
        let mut order: Vec<u32> = (0..s.len() as u32).collect();
        order.sort_by_key(|&i| (score_key(s[i as usize]), i));
        order.truncate(self.k);
        let n = s.len();
        vec![
            HostTensor::u32(&[self.k], order),
            HostTensor::zeros(&[256], crate::tensor::DType::U32),
            HostTensor::zeros(&[work_len(n, self.k)], crate::tensor::DType::U32),
        ]
    }

    pub fn launches(&self, n: usize) -> Vec<Launch> {
        let chunks = n.div_ceil(CHUNK);
        let params = |shift: u32| [n as u32, self.k as u32, chunks as u32, shift];
        let launch = |entry: &'static str, shift: u32, threads: usize| {
            Launch::new("topk.wgsl", entry, &params(shift))
                .bind(Bind::Input { input: 0, part: 0 })
                .bind(Bind::Output { output: 0, part: 0 })
                .bind(Bind::Output { output: 1, part: 0 })
                .bind(Bind::Output { output: 2, part: 0 })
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
        out
    }
}

/// Work scratch: state (4) | less and tie counts per chunk | their offsets | K selected.
fn work_len(n: usize, k: usize) -> usize {
    4 + 4 * n.div_ceil(CHUNK) + k
}
