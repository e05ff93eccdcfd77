//! Helpers the stage builders share: convolutions with folded BatchNorm, 1x1 convs
//! with bias, linears — each one graph node named after its SPEC §5 module path.

use std::collections::HashMap;
use std::sync::Arc;

use super::weights::Weights;
use crate::graph::{Graph, GraphError, ValueId};
use crate::ops::cast::Cast;
use crate::ops::conv::Conv;
use crate::ops::matmul::Linear;
use crate::ops::Op;
use crate::tensor::DType;

/// A stage builder's view of the graph and the weights.
pub struct Builder<'a> {
    pub g: &'a mut Graph,
    pub w: &'a Weights,
    /// Stage values to read back, by SPEC name.
    pub stages: Vec<(String, ValueId)>,
    /// The dtype convolutions store their outputs in: f32, or f16 (storage mode).
    pub storage: DType,
    /// f32 copies of f16 values, made once for the ops that read f32 only.
    widened: HashMap<ValueId, ValueId>,
}

/// How a conv's output is finished.
#[derive(Clone, Copy)]
pub struct Post {
    pub relu: bool,
    pub residual: Option<ValueId>,
}

pub const RELU: Post = Post {
    relu: true,
    residual: None,
};
pub const LINEAR: Post = Post {
    relu: false,
    residual: None,
};

impl<'a> Builder<'a> {
    pub fn new(g: &'a mut Graph, w: &'a Weights, storage: DType) -> Self {
        Self {
            g,
            w,
            stages: Vec::new(),
            storage,
            widened: HashMap::new(),
        }
    }

    /// Adds a node of one output (see [`Builder::node`]).
    pub fn add(
        &mut self,
        name: &str,
        op: impl Into<Op>,
        inputs: &[ValueId],
    ) -> Result<ValueId, GraphError> {
        Ok(self.node(name, op, inputs)?[0])
    }

    /// Adds a node; f16 inputs of an op that reads f32 only go through a cast to f32
    /// (one per value, shared by its readers).
    pub fn node(
        &mut self,
        name: &str,
        op: impl Into<Op>,
        inputs: &[ValueId],
    ) -> Result<Vec<ValueId>, GraphError> {
        let op = op.into();
        let mut ins = Vec::with_capacity(inputs.len());
        for (i, &v) in inputs.iter().enumerate() {
            let half = self.g.value(v).dtype == DType::F16;
            ins.push(if half && !op.reads_f16(i) {
                self.widen(v)?
            } else {
                v
            });
        }
        self.g.node(name, op, &ins)
    }

    fn widen(&mut self, v: ValueId) -> Result<ValueId, GraphError> {
        if let Some(&w) = self.widened.get(&v) {
            return Ok(w);
        }
        let name = format!("{}.f32", self.g.value(v).name);
        let w = self.g.add(&name, Cast { to: DType::F32 }, &[v])?;
        self.widened.insert(v, w);
        Ok(w)
    }

    /// A convolution node, its output stored in the builder's dtype.
    pub fn conv(&mut self, name: &str, conv: Conv, ins: &[ValueId]) -> Result<ValueId, GraphError> {
        let conv = conv.storing(self.storage);
        self.add(name, conv, ins)
    }

    /// Records a stage value under its SPEC name.
    pub fn stage(&mut self, name: &str, v: ValueId) -> ValueId {
        self.stages.push((name.to_string(), v));
        v
    }

    fn conv_node(
        &mut self,
        name: &str,
        conv: Conv,
        x: ValueId,
        post: Post,
    ) -> Result<ValueId, GraphError> {
        let conv = conv.relu(post.relu).with_residual(post.residual.is_some());
        let mut ins = vec![x];
        ins.extend(post.residual);
        self.conv(name, conv, &ins)
    }

    /// `{prefix}.conv{i}` + `{prefix}.bn{i}` folded (`conv`/`bn` names given in full).
    pub fn conv_bn(
        &mut self,
        conv: &str,
        bn: &str,
        x: ValueId,
        stride: usize,
        padding: usize,
        post: Post,
    ) -> Result<ValueId, GraphError> {
        let (weight, bias) = self.w.conv_bn(&format!("{conv}.weight"), bn);
        self.conv_node(
            conv,
            Conv::new(weight, Some(bias), stride, padding),
            x,
            post,
        )
    }

    /// A conv with its own bias (`{name}.weight`, `{name}.bias`), no norm.
    pub fn conv_bias(
        &mut self,
        name: &str,
        x: ValueId,
        padding: usize,
        post: Post,
    ) -> Result<ValueId, GraphError> {
        let weight = self.w.get(&format!("{name}.weight")).clone();
        let bias = self.w.values(&format!("{name}.bias"));
        self.conv_node(name, Conv::new(weight, Some(bias), 1, padding), x, post)
    }

    /// `linear` (`{name}.weight [O, I]`, `{name}.bias`), optionally followed by ReLU.
    pub fn linear(&mut self, name: &str, x: ValueId, relu: bool) -> Result<ValueId, GraphError> {
        let op = Linear {
            weight: Arc::new(self.w.get(&format!("{name}.weight")).clone()),
            bias: Some(self.w.values(&format!("{name}.bias"))),
            relu,
        };
        self.add(name, op, &[x])
    }
}
