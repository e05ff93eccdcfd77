//! Helpers the stage builders share: convolutions with folded BatchNorm, 1x1 convs
//! with bias, linears — each one graph node named after its SPEC §5 module path.

use std::sync::Arc;

use super::weights::Weights;
use crate::graph::{Graph, GraphError, ValueId};
use crate::ops::conv::Conv;
use crate::ops::matmul::Linear;
use crate::ops::Op;

/// A stage builder's view of the graph and the weights.
pub struct Builder<'a> {
    pub g: &'a mut Graph,
    pub w: &'a Weights,
    /// Stage values to read back, by SPEC name.
    pub stages: Vec<(String, ValueId)>,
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

impl Builder<'_> {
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
        self.g.add(name, Op::Conv(conv), &ins)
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
        self.g.add(name, Op::Linear(op), &[x])
    }
}
