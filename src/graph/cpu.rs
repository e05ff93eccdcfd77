//! The cpu backend: runs a graph through the operators' CPU references.

use std::collections::HashMap;
use std::time::Instant;

use super::profile::{NodeTime, Profile};
use super::{Graph, GraphError, ValueId, ValueKind};
use crate::ops::cast::cast_cpu;
use crate::tensor::{DType, HostTensor};

pub struct CpuExecutor {
    graph: Graph,
    /// Use the SIMD GEMM fast path for convolutions and matmuls (the cpu backend);
    /// off, every op runs its plain reference (the test oracle).
    fast: bool,
    order: Vec<usize>,
    last_use: Vec<usize>,
    /// Values a later node or the caller reads.
    read: Vec<bool>,
    profile: Option<Profile>,
}

impl CpuExecutor {
    /// Runs every op through its plain reference: the oracle of the tests.
    pub fn new(graph: Graph) -> Result<Self, GraphError> {
        Self::build(graph, false)
    }

    /// The cpu backend: convolutions and matmuls through the SIMD GEMM fast path.
    pub fn fast(graph: Graph) -> Result<Self, GraphError> {
        Self::build(graph, true)
    }

    fn build(graph: Graph, fast: bool) -> Result<Self, GraphError> {
        let order = graph.topo_order()?;
        let mut last_use = vec![0usize; graph.values.len()];
        let mut read = vec![false; graph.values.len()];
        for (s, &n) in order.iter().enumerate() {
            for v in &graph.nodes[n].inputs {
                last_use[v.0] = s;
                read[v.0] = true;
            }
        }
        for v in &graph.outputs {
            last_use[v.0] = usize::MAX;
            read[v.0] = true;
        }
        Ok(Self {
            graph,
            fast,
            order,
            last_use,
            read,
            profile: None,
        })
    }

    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    pub fn run(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        let inputs = self.graph.check_inputs(inputs)?;
        let mut live: HashMap<ValueId, HostTensor> =
            inputs.into_iter().map(|(id, t)| (id, t.clone())).collect();
        for (i, v) in self.graph.values.iter().enumerate() {
            if let ValueKind::Const(t) = &v.kind {
                live.insert(ValueId(i), (**t).clone());
            }
        }
        let mut profile = Profile {
            nodes: Vec::new(),
            source: "cpu wall clock",
        };
        for (step, &n) in self.order.iter().enumerate() {
            let node = &self.graph.nodes[n];
            let start = Instant::now();
            let outs = self.run_node(n, &live);
            let seconds = start.elapsed().as_secs_f64();
            let in_shapes: Vec<&[usize]> = node
                .inputs
                .iter()
                .map(|v| self.graph.values[v.0].shape.as_slice())
                .collect();
            let out_shapes: Vec<&[usize]> = outs.iter().map(|t| t.shape.as_slice()).collect();
            profile.nodes.push(NodeTime {
                name: node.name.clone(),
                kind: node.op.kind(),
                seconds,
                flops: node.op.flops(&in_shapes, &out_shapes),
                launches: Vec::new(),
            });
            // Outputs nothing reads (an op's scratch) are dropped at once.
            for (id, t) in node.outputs.iter().zip(outs) {
                if self.read[id.0] {
                    live.insert(*id, t);
                }
            }
            for v in &node.inputs {
                if self.last_use[v.0] == step {
                    live.remove(v);
                }
            }
        }
        self.profile = Some(profile);
        Ok(self
            .graph
            .outputs
            .iter()
            .map(|v| live.remove(v).expect("outputs are kept live"))
            .collect())
    }

    /// Runs node `n` on the live values. f16 storage: the references compute in f32 on
    /// the widened inputs, and an f16 output is rounded once, as the kernels store it.
    fn run_node(&self, n: usize, live: &HashMap<ValueId, HostTensor>) -> Vec<HostTensor> {
        let node = &self.graph.nodes[n];
        let widened: Vec<Option<HostTensor>> = node
            .inputs
            .iter()
            .map(|v| {
                let t = &live[v];
                (t.dtype() == DType::F16).then(|| cast_cpu(t, DType::F32))
            })
            .collect();
        let ins: Vec<&HostTensor> = node
            .inputs
            .iter()
            .zip(&widened)
            .map(|(v, w)| w.as_ref().unwrap_or(&live[v]))
            .collect();
        let outs = if self.fast {
            node.op.cpu_fast(&ins)
        } else {
            node.op.cpu(&ins)
        };
        outs.into_iter()
            .zip(&node.outputs)
            .map(|(t, v)| {
                if self.graph.values[v.0].dtype == DType::F16 && t.dtype() == DType::F32 {
                    cast_cpu(&t, DType::F16)
                } else {
                    t
                }
            })
            .collect()
    }

    pub fn profile(&self) -> Option<&Profile> {
        self.profile.as_ref()
    }
}
