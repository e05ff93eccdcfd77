//! Operator graphs: a builder with shape inference, a topological order, a memory
//! plan, and two executors (GPU and CPU) that run the same graph.

mod bind;
pub mod cpu;
pub mod dispatch;
pub mod gpu;
pub mod planner;
pub mod profile;
pub mod storage;

use std::sync::Arc;

use thiserror::Error;

use crate::ops::{Op, OpError};
use crate::tensor::{DType, HostTensor};

/// A value (tensor) of a graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ValueId(pub usize);

/// Where a value comes from.
#[derive(Clone, Debug)]
pub enum ValueKind {
    /// Supplied on every run.
    Input,
    /// Fixed data, uploaded once.
    Const(Arc<HostTensor>),
    /// Produced by a node.
    Computed { node: usize },
}

#[derive(Clone, Debug)]
pub struct Value {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub kind: ValueKind,
}

impl Value {
    pub fn bytes(&self) -> u64 {
        self.shape.iter().product::<usize>() as u64 * self.dtype.size() as u64
    }
}

#[derive(Clone, Debug)]
pub struct Node {
    pub name: String,
    pub op: Op,
    pub inputs: Vec<ValueId>,
    pub outputs: Vec<ValueId>,
}

/// Errors of building or running a graph; each names the node or value at fault.
#[derive(Debug, Error)]
pub enum GraphError {
    #[error("node {node:?}: {source}")]
    Op { node: String, source: OpError },
    #[error("value {0:?} does not exist in this graph")]
    UnknownValue(usize),
    #[error("input {name:?}: expected shape {expected:?} {dtype:?}, got {got:?} {got_dtype:?}")]
    InputMismatch {
        name: String,
        expected: Vec<usize>,
        dtype: DType,
        got: Vec<usize>,
        got_dtype: DType,
    },
    #[error("input {0:?} was not supplied")]
    MissingInput(String),
    #[error("the graph has a cycle through node {0:?}")]
    Cycle(String),
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}

/// A graph under construction and, once built, the thing executors run.
#[derive(Clone, Debug, Default)]
pub struct Graph {
    pub values: Vec<Value>,
    pub nodes: Vec<Node>,
    pub outputs: Vec<ValueId>,
}

impl Graph {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn value(&self, v: ValueId) -> &Value {
        &self.values[v.0]
    }

    /// Adds an input supplied at run time.
    pub fn input(&mut self, name: &str, shape: &[usize], dtype: DType) -> ValueId {
        self.push_value(name, shape.to_vec(), dtype, ValueKind::Input)
    }

    /// Adds constant data.
    pub fn constant(&mut self, name: &str, t: HostTensor) -> ValueId {
        let (shape, dtype) = (t.shape.clone(), t.dtype());
        self.push_value(name, shape, dtype, ValueKind::Const(Arc::new(t)))
    }

    fn push_value(
        &mut self,
        name: &str,
        shape: Vec<usize>,
        dtype: DType,
        kind: ValueKind,
    ) -> ValueId {
        self.values.push(Value {
            name: name.to_string(),
            shape,
            dtype,
            kind,
        });
        ValueId(self.values.len() - 1)
    }

    /// Adds a node, inferring its output shapes; returns its outputs.
    pub fn node(
        &mut self,
        name: &str,
        op: impl Into<Op>,
        inputs: &[ValueId],
    ) -> Result<Vec<ValueId>, GraphError> {
        let op = op.into();
        for v in inputs {
            if v.0 >= self.values.len() {
                return Err(GraphError::UnknownValue(v.0));
            }
        }
        let ins: Vec<(&[usize], DType)> = inputs
            .iter()
            .map(|v| (self.values[v.0].shape.as_slice(), self.values[v.0].dtype))
            .collect();
        let outs = op.infer(&ins).map_err(|source| GraphError::Op {
            node: name.to_string(),
            source,
        })?;
        let node = self.nodes.len();
        let ids: Vec<ValueId> = outs
            .into_iter()
            .enumerate()
            .map(|(i, (shape, dtype))| {
                let vname = if i == 0 {
                    name.to_string()
                } else {
                    format!("{name}:{i}")
                };
                self.push_value(&vname, shape, dtype, ValueKind::Computed { node })
            })
            .collect();
        self.nodes.push(Node {
            name: name.to_string(),
            op,
            inputs: inputs.to_vec(),
            outputs: ids.clone(),
        });
        Ok(ids)
    }

    /// Adds a single-output node.
    pub fn add(
        &mut self,
        name: &str,
        op: impl Into<Op>,
        inputs: &[ValueId],
    ) -> Result<ValueId, GraphError> {
        Ok(self.node(name, op, inputs)?[0])
    }

    /// Marks a value as a graph output (read back after each run).
    pub fn output(&mut self, v: ValueId) {
        if !self.outputs.contains(&v) {
            self.outputs.push(v);
        }
    }

    pub fn inputs(&self) -> Vec<ValueId> {
        (0..self.values.len())
            .filter(|&i| matches!(self.values[i].kind, ValueKind::Input))
            .map(ValueId)
            .collect()
    }

    /// Nodes in dependency order (Kahn's algorithm, ties to the earlier node).
    pub fn topo_order(&self) -> Result<Vec<usize>, GraphError> {
        let n = self.nodes.len();
        let producer = |v: &ValueId| match self.values[v.0].kind {
            ValueKind::Computed { node } => Some(node),
            _ => None,
        };
        let mut indegree = vec![0usize; n];
        let mut users = vec![Vec::new(); n];
        for (i, node) in self.nodes.iter().enumerate() {
            for p in node.inputs.iter().filter_map(producer) {
                indegree[i] += 1;
                users[p].push(i);
            }
        }
        let mut ready: std::collections::BTreeSet<usize> =
            (0..n).filter(|&i| indegree[i] == 0).collect();
        let mut order = Vec::with_capacity(n);
        while let Some(i) = ready.pop_first() {
            order.push(i);
            for &u in &users[i] {
                indegree[u] -= 1;
                if indegree[u] == 0 {
                    ready.insert(u);
                }
            }
        }
        if order.len() != n {
            let stuck = (0..n).find(|i| !order.contains(i)).unwrap_or(0);
            return Err(GraphError::Cycle(self.nodes[stuck].name.clone()));
        }
        Ok(order)
    }

    /// Checks supplied inputs against the graph's declared inputs.
    pub(crate) fn check_inputs<'a>(
        &self,
        supplied: &'a [(ValueId, &'a HostTensor)],
    ) -> Result<Vec<(ValueId, &'a HostTensor)>, GraphError> {
        let mut out = Vec::new();
        for id in self.inputs() {
            let v = &self.values[id.0];
            let (_, t) = supplied
                .iter()
                .find(|(s, _)| *s == id)
                .ok_or_else(|| GraphError::MissingInput(v.name.clone()))?;
            if t.shape != v.shape || t.dtype() != v.dtype {
                return Err(GraphError::InputMismatch {
                    name: v.name.clone(),
                    expected: v.shape.clone(),
                    dtype: v.dtype,
                    got: t.shape.clone(),
                    got_dtype: t.dtype(),
                });
            }
            out.push((id, *t));
        }
        Ok(out)
    }
}

/// One executor over either backend.
pub enum Executor {
    Gpu(Box<gpu::GpuExecutor>),
    Cpu(cpu::CpuExecutor),
}

impl Executor {
    /// Runs the graph once; returns its outputs in `graph.outputs` order.
    pub fn run(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        match self {
            Executor::Gpu(e) => e.run(inputs),
            Executor::Cpu(e) => e.run(inputs),
        }
    }

    /// [`Executor::run`] as a future: the GPU executor awaits its readback (what the
    /// browser must do); the cpu backend runs at once.
    pub async fn run_async(
        &mut self,
        inputs: &[(ValueId, &HostTensor)],
    ) -> Result<Vec<HostTensor>, GraphError> {
        match self {
            Executor::Gpu(e) => e.run_async(inputs).await,
            Executor::Cpu(e) => e.run(inputs),
        }
    }

    /// Device memory: (planned activation bytes, naive activation bytes, constant
    /// bytes); None on the cpu backend.
    pub fn memory(&self) -> Option<(u64, u64, u64)> {
        match self {
            Executor::Gpu(e) => {
                let p = e.memory_plan();
                Some((p.planned_bytes(), p.naive_bytes(), e.const_bytes()))
            }
            Executor::Cpu(_) => None,
        }
    }

    /// Time every launch of a profile run too (GPU adapters, native builds; see
    /// [`gpu::GpuExecutor::set_launch_timing`]); the cpu backend has no launches.
    pub fn set_launch_timing(&mut self, on: bool) {
        if let Executor::Gpu(e) = self {
            e.set_launch_timing(on);
        }
    }

    /// Per-node times of the last run, when measured.
    pub fn profile(&self) -> Option<&profile::Profile> {
        match self {
            Executor::Gpu(e) => e.profile(),
            Executor::Cpu(e) => e.profile(),
        }
    }
}
