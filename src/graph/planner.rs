//! Memory planning: buffers are shared by values whose lifetimes do not overlap.
//!
//! Every (value, part) that lives on the device gets an interval of steps from the
//! step that writes it to the last step that reads it (graph outputs live to the end,
//! inputs from the start). Intervals are placed greedily by size, largest first
//! ("greedy by size" of shared-object planners): each goes into the best-fitting
//! existing slot whose occupants do not overlap it, or a new slot. A node's output
//! never shares a slot with its inputs, because their intervals meet at that node,
//! except an in-place output, which takes its input's slot (that input's interval then
//! runs to the output's last use). [`share`] lets several plans whose graphs run one
//! after another use one set of buffers.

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

/// The step (index into `order`) of each value's last read; graph outputs are read at
/// `order.len()` (the readback), values nobody reads at `i64::MIN`.
pub fn last_uses(graph: &Graph, order: &[usize]) -> Vec<i64> {
    let mut last_use = vec![i64::MIN; graph.values.len()];
    for (s, &n) in order.iter().enumerate() {
        for v in &graph.nodes[n].inputs {
            last_use[v.0] = last_use[v.0].max(s as i64);
        }
    }
    for v in &graph.outputs {
        last_use[v.0] = order.len() as i64;
    }
    last_use
}

/// Plans buffers for the non-constant values of `graph` run in `order`;
/// `part_bytes(value)` gives the byte size of each part of a value, and `over(value)`
/// the input an in-place output is stored over: such an output gets no buffer of its
/// own but that input's, held until the output's last use.
pub fn plan(
    graph: &Graph,
    order: &[usize],
    part_bytes: impl Fn(ValueId) -> Vec<u64>,
    over: impl Fn(ValueId) -> Option<ValueId>,
) -> MemoryPlan {
    let mut step_of_node = vec![0i64; graph.nodes.len()];
    for (s, &n) in order.iter().enumerate() {
        step_of_node[n] = s as i64;
    }
    let last_use = last_uses(graph, order);
    let mut requests: Vec<Request> = Vec::new();
    // The first request of each value's parts, and the value whose buffers each value
    // uses: itself, or for an in-place output its input's root (inputs come before their
    // node's outputs, so the root's requests exist when its output is met).
    let mut first_request = vec![usize::MAX; graph.values.len()];
    let mut root_of: Vec<usize> = (0..graph.values.len()).collect();
    for (i, value) in graph.values.iter().enumerate() {
        let first = match value.kind {
            ValueKind::Const(_) => continue,
            ValueKind::Input => -1,
            ValueKind::Computed { node } => step_of_node[node],
        };
        let last = last_use[i].max(first);
        if let Some(input) = over(ValueId(i)) {
            let root = root_of[input.0];
            root_of[i] = root;
            let r0 = first_request[root];
            for (part, bytes) in part_bytes(ValueId(i)).into_iter().enumerate() {
                let r = &mut requests[r0 + part];
                assert!(r.value.0 == root && r.part == part && r.bytes >= bytes);
                r.last = r.last.max(last);
            }
            continue;
        }
        first_request[i] = requests.len();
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
    // The in-place outputs (the values stored under another's root) take its slots.
    for (i, &root) in root_of.iter().enumerate().filter(|&(i, &r)| r != i) {
        let value = &graph.values[i];
        let ValueKind::Computed { node } = value.kind else {
            unreachable!("an in-place output is computed");
        };
        let first = step_of_node[node];
        for (part, bytes) in part_bytes(ValueId(i)).into_iter().enumerate() {
            let slot = slot_of[first_request[root] + part];
            requests.push(Request {
                value: ValueId(i),
                part,
                bytes,
                first,
                last: last_use[i].max(first),
            });
            slot_of.push(slot);
        }
    }
    MemoryPlan {
        requests,
        slot_of,
        slot_bytes,
    }
}

/// Buffers shared by the plans of graphs that never run at the same time (the engine's
/// image encoder and scene graph): the k-th largest slot of every plan uses buffer k,
/// which is as large as the largest of them. The total is then the sum over k of the
/// largest k-th slot, not the sum of every plan's slots.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SharedSlots {
    /// Bytes of each shared buffer, largest first.
    pub bytes: Vec<u64>,
    /// For each plan, the shared buffer of each of its slots.
    pub of_plan: Vec<Vec<usize>>,
}

impl SharedSlots {
    pub fn total(&self) -> u64 {
        self.bytes.iter().sum()
    }
}

/// Shares buffers between plans whose graphs run one after another.
pub fn share(plans: &[&MemoryPlan]) -> SharedSlots {
    let mut bytes: Vec<u64> = Vec::new();
    let mut of_plan = Vec::with_capacity(plans.len());
    for plan in plans {
        let mut by_size: Vec<usize> = (0..plan.slot_bytes.len()).collect();
        by_size.sort_by(|&a, &b| plan.slot_bytes[b].cmp(&plan.slot_bytes[a]).then(a.cmp(&b)));
        let mut shared = vec![0; plan.slot_bytes.len()];
        for (rank, &slot) in by_size.iter().enumerate() {
            if rank == bytes.len() {
                bytes.push(0);
            }
            bytes[rank] = bytes[rank].max(plan.slot_bytes[slot]);
            shared[slot] = rank;
        }
        of_plan.push(shared);
    }
    SharedSlots { bytes, of_plan }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_of(slot_bytes: &[u64]) -> MemoryPlan {
        MemoryPlan {
            slot_bytes: slot_bytes.to_vec(),
            ..Default::default()
        }
    }

    #[test]
    fn shared_slots_pair_the_plans_slots_by_size() {
        let (a, b) = (plan_of(&[16, 64, 4]), plan_of(&[8, 32, 32, 2, 1]));
        let s = share(&[&a, &b]);
        // Ranks: 64|32, 16|32, 4|8, -|2, -|1.
        assert_eq!(s.bytes, vec![64, 32, 8, 2, 1]);
        assert_eq!(s.of_plan, vec![vec![1, 0, 2], vec![2, 0, 1, 3, 4]]);
        assert_eq!(s.total(), 107);
        assert!(s.total() < a.planned_bytes() + b.planned_bytes());
        for (plan, map) in [&a, &b].iter().zip(&s.of_plan) {
            // Every slot gets a buffer at least its size, no two slots the same one.
            for (slot, &buf) in map.iter().enumerate() {
                assert!(s.bytes[buf] >= plan.slot_bytes[slot]);
            }
            let mut seen = map.clone();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), map.len());
        }
        // One plan alone keeps its own sizes.
        assert_eq!(share(&[&b]).total(), b.planned_bytes());
    }
}
