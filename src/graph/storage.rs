//! Storage planning for the GPU executor, pure: how each value is stored (a shape, a
//! dtype and its row parts under the device's largest storage binding), which slot
//! buffer holds each part ([`planner`]), and whether the plan fits the device before
//! anything is allocated.

use super::planner::{self, MemoryPlan};
use super::{Graph, GraphError, ValueId, ValueKind};
use crate::gpu::GpuError;
use crate::ops::launch::{split_rows, TensorDesc};

/// The storage of every value of `graph`, in value order: tensors whose bytes exceed
/// `max_binding` split into parts along their first axis.
pub fn describe(graph: &Graph, max_binding: u64) -> Result<Vec<TensorDesc>, GraphError> {
    graph
        .values
        .iter()
        .map(|v| {
            // Parts of whole vec4s ([`part_bytes`]) within the limit.
            let parts = split_rows(&v.shape, v.dtype, max_binding / 16 * 16).ok_or_else(|| {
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
                over_input: None,
            })
        })
        .collect()
}

/// Marks the outputs stored over an input of their node ([`TensorDesc::over_input`]):
/// where the op offers it ([`crate::ops::Op::in_place`]), the input is a computed
/// value or a graph input that no later node reads and that is not a graph output (its
/// last use is this node), it is bound only once in that node, and both are stored
/// alike.
pub fn mark_in_place(graph: &Graph, order: &[usize], descs: &mut [TensorDesc]) {
    let last_use = planner::last_uses(graph, order);
    for (s, &n) in order.iter().enumerate() {
        let node = &graph.nodes[n];
        let metas: Vec<_> = node
            .inputs
            .iter()
            .map(|v| (graph.value(*v).shape.as_slice(), graph.value(*v).dtype))
            .collect();
        let Some((o, i)) = node.op.in_place(&metas) else {
            continue;
        };
        let (vin, vout) = (node.inputs[i], node.outputs[o]);
        let ok = !matches!(graph.value(vin).kind, ValueKind::Const(_))
            && last_use[vin.0] == s as i64
            && node.inputs.iter().filter(|&&v| v == vin).count() == 1
            && descs[vin.0].shape == descs[vout.0].shape
            && descs[vin.0].dtype == descs[vout.0].dtype
            && descs[vin.0].parts == descs[vout.0].parts;
        if ok {
            descs[vout.0].over_input = Some(i);
        }
    }
}

/// Bytes of a buffer holding part `part` of `d`: whole vec4s of 32-bit words (a kernel
/// may bind any tensor as vec4s: conv_tiled.wgsl's SHIFT4 reaches the last, partial
/// one), at least one.
pub fn part_bytes(d: &TensorDesc, part: usize) -> u64 {
    let n = d.parts[part].len() * d.row_len();
    ((n * d.dtype.size()) as u64).div_ceil(16).max(1) * 16
}

/// The slots of the non-constant values of `graph` run in `order`; an output marked
/// [`TensorDesc::over_input`] gets its input's slots.
pub fn plan(graph: &Graph, order: &[usize], descs: &[TensorDesc]) -> MemoryPlan {
    let over = |v: ValueId| {
        let i = descs[v.0].over_input?;
        match graph.value(v).kind {
            ValueKind::Computed { node } => Some(graph.nodes[node].inputs[i]),
            _ => None,
        }
    };
    planner::plan(
        graph,
        order,
        |v: ValueId| {
            let d = &descs[v.0];
            (0..d.parts.len()).map(|p| part_bytes(d, p)).collect()
        },
        over,
    )
}

/// Refuses slot buffers (`slot_bytes`: a plan's, or those shared by several plans) the
/// device cannot hold: one over `max_buffer_size`, or more activation bytes than
/// `budget`. (wgpu would report either as an uncaptured error, a panic, once allocating.)
pub fn check_fits(
    slot_bytes: &[u64],
    max_buffer_size: u64,
    budget: Option<u64>,
) -> Result<(), GraphError> {
    if let Some(&big) = slot_bytes.iter().max() {
        if big > max_buffer_size {
            return Err(GraphError::Gpu(GpuError::Validation(format!(
                "a buffer of {big} bytes exceeds the device's max_buffer_size of \
                 {max_buffer_size} bytes"
            ))));
        }
    }
    let total: u64 = slot_bytes.iter().sum();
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
        assert_eq!(part_bytes(&descs[0], 3), 16, "3 halves round up to a vec4");
        let err = describe(&graph(true), 32).unwrap_err().to_string();
        assert!(err.contains("\"x\"") && err.contains("(32 bytes)"), "{err}");
    }

    #[test]
    fn a_part_is_its_rows_padded_to_vec4s() {
        let descs = describe(&graph(false), 20).unwrap();
        let bytes: Vec<u8> = (0..42).collect();
        let mut last: Vec<u8> = (36..42).collect();
        last.resize(16, 0);
        assert_eq!(part_of(&bytes, &descs[0], 3), last);
    }

    #[test]
    fn plans_over_the_device_are_refused() {
        // Both inputs live at once: two slots, 600 bytes rounded to 608 and 42 to 48.
        let g = graph(true);
        let order = g.topo_order().unwrap();
        let descs = describe(&g, 1 << 20).unwrap();
        let plan = plan(&g, &order, &descs);
        assert_eq!(plan.planned_bytes(), 608 + 48);
        assert!(check_fits(&plan.slot_bytes, 1 << 20, None).is_ok());
        let err = check_fits(&plan.slot_bytes, 100, None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("a buffer of 608 bytes exceeds"), "{err}");
        let err = check_fits(&plan.slot_bytes, 1 << 20, Some(100))
            .unwrap_err()
            .to_string();
        assert!(err.contains("656 bytes of activations"), "{err}");
    }

    /// `h = conv1(x)`, `y = conv2(h) + r` (Winograd 3x3x3 convs); `r` is `x`, or a
    /// second input, and `later` nodes read the residual after conv2.
    fn residual_block(r_is_x: bool, later: bool, x_too: bool) -> (Graph, ValueId, ValueId) {
        use crate::ops::conv::Conv;
        use crate::ops::Op;
        use crate::selfcheck::random_tensor;
        let conv = |seed| {
            Conv::new(random_tensor(&[3, 3, 3, 3, 3], seed), None, 1, 1).winograd_min_channels(1)
        };
        let mut g = Graph::new();
        let x = g.input("x", &[3, 5, 5, 5], DType::F32);
        let r = if r_is_x {
            x
        } else {
            g.input("r", &[3, 5, 5, 5], DType::F32)
        };
        let h = g.add("conv1", Op::new(conv(1)), &[x]).unwrap();
        // `x_too`: conv2 reads the residual as its input as well.
        let input = if x_too { r } else { h };
        let y = g
            .add("conv2", Op::new(conv(2).with_residual(true)), &[input, r])
            .unwrap();
        g.output(y);
        if later {
            let z = g.add("later", Op::new(conv(3)), &[r]).unwrap();
            g.output(z);
        }
        (g, r, y)
    }

    #[test]
    fn outputs_are_stored_over_residuals_that_die_there() {
        for (r_is_x, later, x_too, expect) in [
            (true, false, false, true),
            (false, false, false, true),
            (true, true, false, false),
            (false, false, true, false),
        ] {
            let (g, r, y) = residual_block(r_is_x, later, x_too);
            let order = g.topo_order().unwrap();
            let mut descs = describe(&g, 1 << 20).unwrap();
            mark_in_place(&g, &order, &mut descs);
            let case = format!("r_is_x {r_is_x}, later {later}, x_too {x_too}");
            assert_eq!(descs[y.0].over_input.is_some(), expect, "{case}");
            let p = plan(&g, &order, &descs);
            assert_eq!(p.slot(r, 0) == p.slot(y, 0), expect, "{case}");
            // No slot holds two values at once, in-place pairs aside.
            for (a, ra) in p.requests.iter().enumerate() {
                for (b, rb) in p.requests.iter().enumerate().skip(a + 1) {
                    let pair = [ra.value, rb.value];
                    let aliased = expect && pair.contains(&r) && pair.contains(&y);
                    if p.slot_of[a] == p.slot_of[b] && !aliased {
                        assert!(ra.last < rb.first || rb.last < ra.first, "{case}: overlap");
                    }
                }
            }
            // The residual's buffer is held until y's last use (the graph's end).
            if expect {
                let held = p
                    .requests
                    .iter()
                    .find(|q| q.value == r)
                    .map(|q| q.last)
                    .unwrap();
                assert_eq!(held, order.len() as i64, "{case}");
            }
        }
    }
}
