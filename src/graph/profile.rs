//! Per-node times of one run and the table `sphere bench` prints.

use std::fmt::Write as _;

/// Time and work of one node.
#[derive(Clone, Debug)]
pub struct NodeTime {
    pub name: String,
    pub kind: &'static str,
    pub seconds: f64,
    pub flops: u64,
}

/// Times of every node of one run, in execution order.
#[derive(Clone, Debug, Default)]
pub struct Profile {
    pub nodes: Vec<NodeTime>,
    /// "gpu timestamps" or "cpu wall clock".
    pub source: &'static str,
}

impl Profile {
    pub fn total_seconds(&self) -> f64 {
        self.nodes.iter().map(|n| n.seconds).sum()
    }

    /// A table: node, op, time, share, GFLOP/s.
    pub fn table(&self) -> String {
        let total = self.total_seconds().max(1e-12);
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<32} {:<12} {:>10} {:>7} {:>9}",
            "node", "op", "ms", "share", "GFLOP/s"
        );
        for n in &self.nodes {
            let _ = writeln!(
                s,
                "{:<32} {:<12} {:>10.3} {:>6.1}% {:>9.2}",
                n.name,
                n.kind,
                n.seconds * 1e3,
                100.0 * n.seconds / total,
                n.flops as f64 / n.seconds.max(1e-12) / 1e9
            );
        }
        let _ = writeln!(
            s,
            "{:<32} {:<12} {:>10.3} ({})",
            "total",
            "",
            total * 1e3,
            self.source
        );
        s
    }
}
