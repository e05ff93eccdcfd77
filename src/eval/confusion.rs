//! The N x N confusion matrix of SPEC §7, accumulated over a whole split.
use crate::data::IGNORE;

/// Counts of (predicted class, ground-truth class) pairs over scored voxels.
///
/// Rows are predictions and columns ground truth, as `conf[pred, gt]` in
/// semantic-kitti-api's `iouEval`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfusionMatrix {
    n: usize,
    counts: Vec<u64>,
}

/// A class outside 0..N in an input array.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{which} class {class} at voxel {voxel} is outside 0..{n}")]
pub struct ClassOutOfRange {
    /// "predicted" or "ground-truth".
    pub which: &'static str,
    pub class: u8,
    pub voxel: usize,
    pub n: usize,
}

/// Array lengths of one frame that do not agree.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Class(#[from] ClassOutOfRange),
    #[error("prediction has {pred} voxels, ground truth {gt}, invalid mask {invalid}")]
    Lengths {
        pred: usize,
        gt: usize,
        invalid: usize,
    },
}

impl ConfusionMatrix {
    /// An all-zero matrix over `n` classes.
    pub fn new(n: usize) -> Self {
        ConfusionMatrix {
            n,
            counts: vec![0; n * n],
        }
    }

    /// Number of classes.
    pub fn num_classes(&self) -> usize {
        self.n
    }

    /// Count of voxels predicted `pred` whose ground truth is `gt`.
    pub fn get(&self, pred: usize, gt: usize) -> u64 {
        self.counts[pred * self.n + gt]
    }

    /// Adds `count` voxels predicted `pred` with ground truth `gt`.
    pub fn add(&mut self, pred: usize, gt: usize, count: u64) {
        self.counts[pred * self.n + gt] += count;
    }

    /// Total of all counts (scored voxels).
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Adds one frame: `pred` and `gt` are classes per voxel (gt after the completion
    /// rule), `invalid` the `.invalid` mask. Voxels with `gt == 255` or `invalid` are
    /// skipped (SPEC §7 mask). A class >= N anywhere scored is an error, and the matrix is
    /// left unchanged.
    pub fn add_frame(
        &mut self,
        pred: &[u8],
        gt: &[u8],
        invalid: &[bool],
    ) -> Result<(), FrameError> {
        if pred.len() != gt.len() || gt.len() != invalid.len() {
            return Err(FrameError::Lengths {
                pred: pred.len(),
                gt: gt.len(),
                invalid: invalid.len(),
            });
        }
        let mut frame = ConfusionMatrix::new(self.n);
        for (voxel, ((&p, &g), &inv)) in pred.iter().zip(gt).zip(invalid).enumerate() {
            if g == IGNORE || inv {
                continue;
            }
            let out = |which, class| ClassOutOfRange {
                which,
                class,
                voxel,
                n: self.n,
            };
            if g as usize >= self.n {
                return Err(out("ground-truth", g).into());
            }
            if p as usize >= self.n {
                return Err(out("predicted", p).into());
            }
            frame.counts[p as usize * self.n + g as usize] += 1;
        }
        self.merge(&frame);
        Ok(())
    }

    /// Adds another matrix of the same size (e.g. from another frame or thread).
    ///
    /// # Panics
    /// If the class counts differ.
    pub fn merge(&mut self, other: &ConfusionMatrix) {
        assert_eq!(
            self.n, other.n,
            "merging confusion matrices of different sizes"
        );
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// Rows (predictions) of counts.
    pub fn rows(&self) -> Vec<Vec<u64>> {
        self.counts.chunks(self.n).map(<[u64]>::to_vec).collect()
    }
}
