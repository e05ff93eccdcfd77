//! Memory planning: buffers are shared by values whose lifetimes do not overlap.
//!
//! Every (value, part) that lives on the device gets an interval of steps from the
//! step that writes it to the last step that reads it (graph outputs live to the end,
//! inputs from the start). Intervals are placed greedily by size, largest first
//! ("greedy by size" of shared-object planners): each goes into the best-fitting
//! existing slot whose occupants do not overlap it, or a new slot. A node's output
//! never shares a slot with its inputs, because their intervals meet at that node.

use super::{Graph, ValueId, ValueKind};

/// One buffer request of the plan.
#[derive(Clone, Debug)]
pub struct Request {
    pub value: ValueId,
    pub part: usize,
    pub bytes: u64,
    /// First and last step (inclusive) the buffer must hold its data; inputs start at -1.
    pub first: i64,
    pub last: i64,
}

/// The result: which slot each request uses and how big the slots are.
#[derive(Clone, Debug, Default)]
pub struct MemoryPlan {
    pub requests: Vec<Request>,
    /// Slot index of each request.
    pub slot_of: Vec<usize>,
    pub slot_bytes: Vec<u64>,
}

impl MemoryPlan {
    /// Bytes of all slots: the planned peak for activations.
    pub fn planned_bytes(&self) -> u64 {
        self.slot_bytes.iter().sum()
    }
    /// Bytes without reuse: one buffer per value.
    pub fn naive_bytes(&self) -> u64 {
        self.requests.iter().map(|r| r.bytes).sum()
    }
    /// The slot holding part `part` of `value`.
    pub fn slot(&self, value: ValueId, part: usize) -> Option<usize> {
        self.requests
            .iter()
            .position(|r| r.value == value && r.part == part)
            .map(|i| self.slot_of[i])
    }
}

/// Plans buffers for the non-constant values of `graph` run in `order`;
/// `part_bytes(value)` gives the byte size of each part of a value.
pub fn plan(
    graph: &Graph,
    order: &[usize],
    part_bytes: impl Fn(ValueId) -> Vec<u64>,
) -> MemoryPlan {
    let steps = order.len() as i64;
    let mut step_of_node = vec![0i64; graph.nodes.len()];
    for (s, &n) in order.iter().enumerate() {
        step_of_node[n] = s as i64;
    }
    let mut last_use = vec![i64::MIN; graph.values.len()];
    for (s, &n) in order.iter().enumerate() {
        for v in &graph.nodes[n].inputs {
            last_use[v.0] = last_use[v.0].max(s as i64);
        }
    }
    for v in &graph.outputs {
        last_use[v.0] = steps;
    }
    let mut requests = Vec::new();
    for (i, value) in graph.values.iter().enumerate() {
        let first = match value.kind {
            ValueKind::Const(_) => continue,
            ValueKind::Input => -1,
            ValueKind::Computed { node } => step_of_node[node],
        };
        let last = last_use[i].max(first);
        for (part, bytes) in part_bytes(ValueId(i)).into_iter().enumerate() {
            requests.push(Request {
                value: ValueId(i),
                part,
                bytes,
                first,
                last,
            });
        }
    }
    let mut by_size: Vec<usize> = (0..requests.len()).collect();
    by_size.sort_by(|&a, &b| requests[b].bytes.cmp(&requests[a].bytes).then(a.cmp(&b)));
    let mut slot_of = vec![usize::MAX; requests.len()];
    let mut slot_bytes: Vec<u64> = Vec::new();
    let mut slot_users: Vec<Vec<usize>> = Vec::new();
    for &r in &by_size {
        let req = &requests[r];
        let free = |slot: &Vec<usize>| {
            slot.iter()
                .all(|&o| requests[o].last < req.first || req.last < requests[o].first)
        };
        // Best fit: the smallest free slot that is big enough, else the largest free one.
        let mut best: Option<usize> = None;
        for s in 0..slot_bytes.len() {
            if !free(&slot_users[s]) {
                continue;
            }
            best = Some(match best {
                None => s,
                Some(b) => {
                    let (fits_s, fits_b) = (slot_bytes[s] >= req.bytes, slot_bytes[b] >= req.bytes);
                    match (fits_s, fits_b) {
                        (true, false) => s,
                        (true, true) if slot_bytes[s] < slot_bytes[b] => s,
                        (false, false) if slot_bytes[s] > slot_bytes[b] => s,
                        _ => b,
                    }
                }
            });
        }
        let s = best.unwrap_or_else(|| {
            slot_bytes.push(0);
            slot_users.push(Vec::new());
            slot_bytes.len() - 1
        });
        slot_bytes[s] = slot_bytes[s].max(req.bytes);
        slot_users[s].push(r);
        slot_of[r] = s;
    }
    MemoryPlan {
        requests,
        slot_of,
        slot_bytes,
    }
}
