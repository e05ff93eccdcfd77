//! The fused head at the `full` config's worst case on llvmpipe: all 1024 Gaussians in
//! one tile with 128 channels. llvmpipe silently ends an invocation's loops after 65535
//! iterations in all (see the SGM aggregation); the per-voxel loop over a tile's
//! Gaussians must stay correct there, so the result must equal the CPU reference.
mod common;
use sphere::graph::cpu::CpuExecutor;
use sphere::graph::gpu::GpuExecutor;
use sphere::ops::head::HeadSplat;
use sphere::ops::Op;
use sphere::selfcheck::{random_tensor, random_values};
use sphere::Graph;
use std::sync::Arc;

#[test]
fn head_with_1024_gaussians_in_one_tile_equals_the_reference() {
    for (c, k) in [(128usize, 1024usize)] {
        let n = 20;
        let f = random_tensor(&[c, 9, 7, 4], 12);
        let r = random_values(k * 11, 13);
        let mut g = Vec::new();
        for i in 0..k {
            let q = &r[i * 11 + 6..i * 11 + 10];
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            // Every mean within half a voxel of one point: one tile holds them all.
            g.extend([
                4.5 + 0.5 * r[i * 11],
                3.5 + 0.5 * r[i * 11 + 1],
                2.0 + 0.5 * r[i * 11 + 2],
            ]);
            g.extend((3..6).map(|j| 0.6 + 0.4 * r[i * 11 + j]));
            g.extend(q.iter().map(|v| v / norm));
            g.push(0.5 + 0.4 * r[i * 11 + 10]);
        }
        let gauss = sphere::HostTensor::f32(&[k, 11], g);
        let f_exp = random_tensor(&[k, n * 4], 14);
        let head = HeadSplat {
            upsample: 2,
            sh_degree: 1,
            classes: n,
            norm_weight: random_values(c, 15),
            norm_bias: random_values(c, 16),
            eps: 1e-5,
            linear_weight: Arc::new(random_values(n * c, 17)),
            linear_bias: random_values(n, 18),
            with_gaussians: true,
            keep_logits: true,
        };
        let mut gr = Graph::new();
        let ins = [f.clone(), gauss.clone(), f_exp.clone()];
        let ids: Vec<_> = ins
            .iter()
            .enumerate()
            .map(|(i, t)| gr.input(&format!("in{i}"), &t.shape, t.dtype()))
            .collect();
        let outs = gr.node("head", Op::HeadSplat(head), &ids).unwrap();
        for o in &outs {
            gr.output(*o);
        }
        let refs: Vec<_> = ids.iter().copied().zip(ins.iter()).collect();
        let got = GpuExecutor::new(common::ctx(), gr.clone())
            .unwrap()
            .run(&refs)
            .unwrap();
        let want = CpuExecutor::new(gr).unwrap().run(&refs).unwrap();
        let last = outs.len() - 1;
        let err = got[last].max_abs_diff(&want[last]);
        let lab = got[0]
            .as_u32()
            .iter()
            .zip(want[0].as_u32())
            .filter(|(a, b)| a != b)
            .count();
        println!(
            "C={c} K={k}: V_gauss max abs err {err:e} (max {}), labels differ {lab}",
            want[last].max_abs()
        );
        assert!(
            err <= 1e-5 * want[last].max_abs().max(1.0),
            "V_gauss error {err}"
        );
        assert_eq!(lab, 0, "labels differ");
    }
}
