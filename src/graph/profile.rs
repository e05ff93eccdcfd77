//! Per-node times of one run and the table `sphere bench` prints.

use std::fmt::Write as _;

/// Time and work of one node.
#[derive(Clone, Debug)]
pub struct NodeTime {
    pub name: String,
    pub kind: &'static str,
    pub seconds: f64,
    pub flops: u64,
    /// Its launches' times by kernel, in first-launch order, when the run timed each
    /// launch (`GpuExecutor::set_launch_timing`); else empty.
    pub launches: Vec<LaunchTime>,
}

/// The launches of one kernel (`shader.wgsl:entry`) within a node.
#[derive(Clone, Debug, PartialEq)]
pub struct LaunchTime {
    pub kernel: String,
    pub seconds: f64,
    pub count: usize,
}

/// Times of every node of one run, in execution order.
#[derive(Clone, Debug, Default)]
pub struct Profile {
    pub nodes: Vec<NodeTime>,
    /// "gpu timestamps" or "cpu wall clock".
    pub source: &'static str,
}

/// Adds `l` to its kernel's entry of `list`, or appends it (first-launch order).
pub fn add_launches(list: &mut Vec<LaunchTime>, l: &LaunchTime) {
    match list.iter_mut().find(|m| m.kernel == l.kernel) {
        Some(m) => {
            m.seconds += l.seconds;
            m.count += l.count;
        }
        None => list.push(l.clone()),
    }
}

impl Profile {
    pub fn total_seconds(&self) -> f64 {
        self.nodes.iter().map(|n| n.seconds).sum()
    }

    /// Adds the times and work of `other`, a profile of the same graph's nodes (e.g.
    /// the image encoder's for another image).
    pub fn accumulate(&mut self, other: &Profile) {
        for (a, n) in self.nodes.iter_mut().zip(&other.nodes) {
            a.seconds += n.seconds;
            a.flops += n.flops;
            for l in &n.launches {
                add_launches(&mut a.launches, l);
            }
        }
    }

    /// Every node's launches summed by kernel over the whole profile, the slowest
    /// first (ties by name): empty unless the run timed each launch.
    pub fn kernels(&self) -> Vec<LaunchTime> {
        let mut out: Vec<LaunchTime> = Vec::new();
        for l in self.nodes.iter().flat_map(|n| &n.launches) {
            add_launches(&mut out, l);
        }
        out.sort_by(|a, b| {
            b.seconds
                .total_cmp(&a.seconds)
                .then(a.kernel.cmp(&b.kernel))
        });
        out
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

/// wgpu allows at most this many queries in one query set.
const MAX_QUERIES_PER_SET: usize = 4096;

/// GPU timestamps around every compute pass of a run (one pass a node): query sets,
/// their resolve buffers and the mappable copies the executor reads back.
pub struct GpuTimer {
    sets: Vec<wgpu::QuerySet>,
    resolve: Vec<wgpu::Buffer>,
    readback: Vec<wgpu::Buffer>,
    passes: usize,
}

impl GpuTimer {
    /// Timestamps for `passes` compute passes (two queries each).
    pub fn new(device: &wgpu::Device, passes: usize) -> Self {
        use wgpu::BufferUsages as U;
        let total = (passes * 2).max(2);
        let mut t = Self {
            sets: Vec::new(),
            resolve: Vec::new(),
            readback: Vec::new(),
            passes,
        };
        for start in (0..total).step_by(MAX_QUERIES_PER_SET) {
            let count = (total - start).min(MAX_QUERIES_PER_SET);
            t.sets
                .push(device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("node times"),
                    ty: wgpu::QueryType::Timestamp,
                    count: count as u32,
                }));
            let ticks = |label, usage| {
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: count as u64 * 8,
                    usage,
                    mapped_at_creation: false,
                })
            };
            t.resolve
                .push(ticks("timestamps", U::QUERY_RESOLVE | U::COPY_SRC));
            t.readback
                .push(ticks("timestamps readback", U::MAP_READ | U::COPY_DST));
        }
        t
    }

    /// The timestamp writes at the start and end of pass `pass`.
    pub fn writes(&self, pass: usize) -> wgpu::ComputePassTimestampWrites<'_> {
        let q = ((pass * 2) % MAX_QUERIES_PER_SET) as u32;
        wgpu::ComputePassTimestampWrites {
            query_set: &self.sets[pass * 2 / MAX_QUERIES_PER_SET],
            beginning_of_pass_write_index: Some(q),
            end_of_pass_write_index: Some(q + 1),
        }
    }

    /// Resolves every query and copies it to the readback buffers.
    pub fn resolve(&self, encoder: &mut wgpu::CommandEncoder) {
        for (k, set) in self.sets.iter().enumerate() {
            let count = (self.passes * 2 - k * MAX_QUERIES_PER_SET).min(MAX_QUERIES_PER_SET);
            encoder.resolve_query_set(set, 0..count as u32, &self.resolve[k], 0);
            encoder.copy_buffer_to_buffer(
                &self.resolve[k],
                0,
                &self.readback[k],
                0,
                self.resolve[k].size(),
            );
        }
    }

    /// The buffers to map after the run, in order.
    pub fn readback(&self) -> &[wgpu::Buffer] {
        &self.readback
    }
}

/// Seconds of each pass from the mapped readback bytes (begin and end ticks a pass)
/// and the queue's timestamp period in nanoseconds a tick.
pub fn pass_seconds(mapped: &[Vec<u8>], passes: usize, period_ns: f64) -> Vec<f64> {
    let ticks: Vec<u64> = mapped
        .iter()
        .flat_map(|b| bytemuck::pod_collect_to_vec::<u8, u64>(b))
        .collect();
    (0..passes)
        .map(|i| ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period_ns * 1e-9)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pass_times_come_from_tick_pairs() {
        let ticks: Vec<u64> = vec![100, 300, 300, 250, 1000, 1500];
        let mapped = vec![bytemuck::cast_slice(&ticks).to_vec()];
        // A pass whose end reads before its start (a reset counter) counts as 0.
        let got = pass_seconds(&mapped, 3, 2.0);
        for (g, want) in got.iter().zip([400e-9, 0.0, 1000e-9]) {
            assert!((g - want).abs() < 1e-15, "{got:?}");
        }
    }

    fn node(name: &str, launches: &[(&str, f64, usize)]) -> NodeTime {
        NodeTime {
            name: name.into(),
            kind: "conv2d",
            seconds: launches.iter().map(|l| l.1).sum(),
            flops: 10,
            launches: launches
                .iter()
                .map(|&(kernel, seconds, count)| LaunchTime {
                    kernel: kernel.into(),
                    seconds,
                    count,
                })
                .collect(),
        }
    }

    /// Kernels sum over nodes, slowest first; accumulating a second image's profile
    /// adds node times, work and launches kernel by kernel.
    #[test]
    fn kernels_sum_launches_over_nodes_and_profiles() {
        let mut p = Profile {
            nodes: vec![
                node(
                    "a",
                    &[("stage.wgsl:main", 0.5, 1), ("conv.wgsl:k1", 1.0, 2)],
                ),
                node("b", &[("conv.wgsl:k1", 2.0, 3)]),
            ],
            source: "host clock a launch",
        };
        let k = p.kernels();
        assert_eq!(k.len(), 2);
        assert_eq!(
            (k[0].kernel.as_str(), k[0].seconds, k[0].count),
            ("conv.wgsl:k1", 3.0, 5)
        );
        assert_eq!(
            (k[1].kernel.as_str(), k[1].seconds, k[1].count),
            ("stage.wgsl:main", 0.5, 1)
        );
        let other = Profile {
            nodes: vec![
                node(
                    "a",
                    &[("stage.wgsl:main", 0.25, 1), ("pool.wgsl:main", 4.0, 1)],
                ),
                node("b", &[("conv.wgsl:k1", 1.0, 1)]),
            ],
            source: "host clock a launch",
        };
        p.accumulate(&other);
        assert_eq!(p.nodes[0].seconds, 1.5 + 4.25);
        assert_eq!(p.nodes[1].flops, 20);
        let k = p.kernels();
        let got: Vec<_> = k
            .iter()
            .map(|l| (l.kernel.as_str(), l.seconds, l.count))
            .collect();
        assert_eq!(
            got,
            [
                ("conv.wgsl:k1", 4.0, 6),
                ("pool.wgsl:main", 4.0, 1),
                ("stage.wgsl:main", 0.75, 2)
            ]
        );
    }

    #[test]
    fn the_table_lists_every_node_and_the_total() {
        let p = Profile {
            nodes: vec![NodeTime {
                name: "conv".into(),
                kind: "conv3d",
                seconds: 0.002,
                flops: 4_000_000,
                launches: Vec::new(),
            }],
            source: "gpu timestamps",
        };
        let t = p.table();
        assert!(
            t.contains("conv3d") && t.contains("2.000") && t.contains("100.0%"),
            "{t}"
        );
        assert!(t.contains("(gpu timestamps)"), "{t}");
    }
}
