//! Scores from a confusion matrix (SPEC §7), computed as semantic-kitti-api's
//! `evaluate_completion.py` does.
use serde::Serialize;

use super::confusion::ConfusionMatrix;

/// The 1e-15 of `iouEval.getIoU`: IoU_c = tp / (tp + fp + fn + 1e-15).
pub const IOU_EPSILON: f64 = 1e-15;
/// The `np.finfo(np.float32).eps` that `evaluate_completion.py` adds to the SC precision
/// and recall denominators.
pub const SC_EPSILON: f64 = f32::EPSILON as f64;

/// Scores of one split, as fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scores {
    /// IoU of every class 0..N-1 (class 0, empty, is reported but not in the mean).
    pub class_iou: Vec<f64>,
    /// Classes with no voxel in prediction or ground truth: IoU 0, still in the mean.
    pub absent: Vec<bool>,
    /// Mean of `class_iou[1..]`.
    pub miou: f64,
    /// Scene-completion IoU: classes 1..N-1 as one "occupied" class.
    pub sc_iou: f64,
    /// Scene-completion precision tp / (tp + fp).
    pub sc_precision: f64,
    /// Scene-completion recall tp / (tp + fn).
    pub sc_recall: f64,
}

impl Scores {
    /// Computes every score from `cm` (rows = predictions).
    pub fn from_confusion(cm: &ConfusionMatrix) -> Scores {
        let n = cm.num_classes();
        let mut class_iou = Vec::with_capacity(n);
        let mut absent = Vec::with_capacity(n);
        for c in 0..n {
            let tp = cm.get(c, c);
            let pred_c: u64 = (0..n).map(|g| cm.get(c, g)).sum();
            let gt_c: u64 = (0..n).map(|p| cm.get(p, c)).sum();
            let (fp, fn_) = (pred_c - tp, gt_c - tp);
            class_iou.push(tp as f64 / ((tp + fp + fn_) as f64 + IOU_EPSILON));
            absent.push(pred_c == 0 && gt_c == 0);
        }
        let miou = if n > 1 {
            class_iou[1..].iter().sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };

        // Occupied = class > 0, in prediction (rows) and ground truth (columns).
        let mut tp = 0u64;
        let mut pred_occupied = 0u64;
        let mut gt_occupied = 0u64;
        for p in 0..n {
            for g in 0..n {
                let v = cm.get(p, g);
                if p > 0 && g > 0 {
                    tp += v;
                }
                if p > 0 {
                    pred_occupied += v;
                }
                if g > 0 {
                    gt_occupied += v;
                }
            }
        }
        // Official: conf[1:,1:].sum() / (conf.sum() - conf[0,0]) = tp / (tp + fp + fn).
        let union = cm.total() - cm.get(0, 0);
        let sc_iou = if union == 0 {
            0.0
        } else {
            tp as f64 / union as f64
        };
        Scores {
            class_iou,
            absent,
            miou,
            sc_iou,
            sc_precision: tp as f64 / (pred_occupied as f64 + SC_EPSILON),
            sc_recall: tp as f64 / (gt_occupied as f64 + SC_EPSILON),
        }
    }
}
