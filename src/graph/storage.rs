//! Storage planning for the GPU executor, pure: how each value is stored (a shape, a
//! dtype and its row parts under the device's largest storage binding), which slot
//! buffer holds each part ([`planner`]), and whether the plan fits the device before
//! anything is allocated.

use super::planner::{self, MemoryPlan};
use super::{Graph, GraphError, ValueId};
use crate::gpu::GpuError;
use crate::ops::launch::{split_rows, TensorDesc};

/// The storage of every value of `graph`, in value order: tensors whose bytes exceed
/// `max_binding` split into parts along their first axis.
pub fn describe(graph: &Graph, max_binding: u64) -> Result<Vec<TensorDesc>, GraphError> {
    graph
        .values
        .iter()
        .map(|v| {
            let parts = split_rows(&v.shape, v.dtype, max_binding).ok_or_else(|| {
                GraphError::Gpu(GpuError::Validation(format!(
                    "value {:?} of shape {:?}: one row along its first axis exceeds the \
                     device's largest storage binding ({max_binding} bytes)",
                    v.name, v.shape
                )))
            })?;
            Ok(TensorDesc {
                shape: v.shape.clone(),
                dtype: v.dtype,
                parts,
            })
        })
        .collect()
}

/// Bytes of a buffer holding part `part` of `d`: whole 32-bit words, at least one.
pub fn part_bytes(d: &TensorDesc, part: usize) -> u64 {
    let n = d.parts[part].len() * d.row_len();
    ((n * d.dtype.size()) as u64).div_ceil(4).max(1) * 4
}

/// The slots of the non-constant values of `graph` run in `order`.
pub fn plan(graph: &Graph, order: &[usize], descs: &[TensorDesc]) -> MemoryPlan {
    planner::plan(graph, order, |v: ValueId| {
        let d = &descs[v.0];
        (0..d.parts.len()).map(|p| part_bytes(d, p)).collect()
    })
}

/// Refuses a plan the device cannot hold: a slot over `max_buffer_size`, or more
/// activation bytes than `budget`. (wgpu would report either as an uncaptured error,
/// a panic, once allocating.)
pub fn check_fits(
    plan: &MemoryPlan,
    max_buffer_size: u64,
    budget: Option<u64>,
) -> Result<(), GraphError> {
    if let Some(&big) = plan.slot_bytes.iter().max() {
        if big > max_buffer_size {
            return Err(GraphError::Gpu(GpuError::Validation(format!(
                "a buffer of {big} bytes exceeds the device's max_buffer_size of \
                 {max_buffer_size} bytes"
            ))));
        }
    }
    let total = plan.planned_bytes();
    if let Some(budget) = budget {
        if total > budget {
            return Err(GraphError::Gpu(GpuError::Validation(format!(
                "the graph needs {total} bytes of activations, more than the {budget} bytes \
                 allowed (GpuOptions::memory_budget / SPHERE_MAX_DEVICE_BYTES)"
            ))));
        }
    }
    Ok(())
}

/// The bytes of part `part` of a host tensor's bytes `bytes` stored as `d`, zero-padded
/// to the part's buffer size.
pub fn part_of(bytes: &[u8], d: &TensorDesc, part: usize) -> Vec<u8> {
    let row = d.row_len() * d.dtype.size();
    let rows = &d.parts[part];
    let mut chunk = bytes[rows.start * row..rows.end * row].to_vec();
    chunk.resize(part_bytes(d, part) as usize, 0);
    chunk
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::DType;

    /// x: 60 bytes a row; h: 6 bytes a row.
    fn graph(with_x: bool) -> Graph {
        let mut g = Graph::new();
        if with_x {
            let x = g.input("x", &[10, 3, 5], DType::F32);
            g.output(x);
        }
        let h = g.input("h", &[7, 3], DType::F16);
        g.output(h);
        g
    }

    #[test]
    fn values_over_the_binding_limit_split_into_row_parts() {
        let descs = describe(&graph(true), 128).unwrap();
        assert_eq!(descs[0].parts, vec![0..2, 2..4, 4..6, 6..8, 8..10]);
        assert!(descs[1].is_single());
        // f16 parts hold an even number of rows, so that each starts on a 32-bit word.
        let descs = describe(&graph(false), 20).unwrap();
        assert_eq!(descs[0].parts, vec![0..2, 2..4, 4..6, 6..7]);
        assert_eq!(part_bytes(&descs[0], 3), 8, "3 halves round up to 2 words");
        let err = describe(&graph(true), 32).unwrap_err().to_string();
        assert!(err.contains("\"x\"") && err.contains("(32 bytes)"), "{err}");
    }

    #[test]
    fn a_part_is_its_rows_padded_to_words() {
        let descs = describe(&graph(false), 20).unwrap();
        let bytes: Vec<u8> = (0..42).collect();
        assert_eq!(
            part_of(&bytes, &descs[0], 3),
            vec![36, 37, 38, 39, 40, 41, 0, 0]
        );
    }

    #[test]
    fn plans_over_the_device_are_refused() {
        // Both inputs live at once: two slots, 600 bytes and 42 rounded to 44.
        let g = graph(true);
        let order = g.topo_order().unwrap();
        let descs = describe(&g, 1 << 20).unwrap();
        let plan = plan(&g, &order, &descs);
        assert_eq!(plan.planned_bytes(), 600 + 44);
        assert!(check_fits(&plan, 1 << 20, None).is_ok());
        let err = check_fits(&plan, 100, None).unwrap_err().to_string();
        assert!(err.contains("a buffer of 600 bytes exceeds"), "{err}");
        let err = check_fits(&plan, 1 << 20, Some(100))
            .unwrap_err()
            .to_string();
        assert!(err.contains("644 bytes of activations"), "{err}");
    }
}
