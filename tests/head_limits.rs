//! The fused head at the `full` config's worst case on llvmpipe: all 1024 Gaussians in
//! one tile with 128 channels. llvmpipe silently ends an invocation's loops after 65535
//! iterations in all (see the SGM aggregation); the per-voxel loop over a tile's
//! Gaussians must stay correct there, so the result must equal the CPU reference.
mod common;

/// Voxels whose label (output 0) differs between the GPU run and the reference.
fn differing_labels(got: &[sphere::HostTensor], want: &[sphere::HostTensor]) -> usize {
    got[0]
        .as_u32()
        .iter()
        .zip(want[0].as_u32())
        .filter(|(a, b)| a != b)
        .count()
}

#[test]
fn head_with_1024_gaussians_in_one_tile_equals_the_reference() {
    // 128 channels: one voxel a thread; 64: pairs; 32: blocks of 2 x 2; 16: blocks of
    // 2 x 2 x 2, whose threads add 8 voxels' worth of Gaussians (u = 4 as in `small`,
    // u = 2 as `full`).
    for (c, k, u) in [(128, 1024, 2), (64, 1024, 2), (32, 1024, 4), (16, 1024, 2)] {
        // Every mean within half a voxel of one point: one tile holds them all.
        let (op, ins) = common::head_case_upsampled(c, k, [0.5; 3], u);
        let (got, want) = common::run_node_outputs(common::ctx(), op, &ins, 4);
        let err = got[3].max_abs_diff(&want[3]);
        let lab = differing_labels(&got, &want);
        println!(
            "C={c} K={k} u={u}: V_gauss max abs err {err:e} (max {}), labels differ {lab}",
            want[3].max_abs()
        );
        assert!(
            err <= 1e-5 * want[3].max_abs().max(1.0),
            "C={c} u={u}: V_gauss error {err}"
        );
        assert_eq!(lab, 0, "C={c} u={u}: labels differ");
    }
}

/// The head at upsample factors 1 to 4 and 6 (the configs use 2 and 4; 6 pairs voxels
/// from odd indices as 2 does): the trilinear taps, the blocks of voxels, the tile
/// binning and the Gaussians must be the reference's at each.
#[test]
fn head_equals_the_reference_at_every_upsample_factor() {
    for (u, c, k) in [(4, 5, 40), (3, 7, 30), (2, 16, 60), (1, 3, 20), (6, 9, 30)] {
        let (op, ins) = common::head_case_upsampled(c, k, [4.0, 3.0, 2.0], u);
        let (got, want) = common::run_node_outputs(common::ctx(), op, &ins, 4);
        let lab = differing_labels(&got, &want);
        let ev = got[2].max_abs_diff(&want[2]);
        let eg = got[3].max_abs_diff(&want[3]);
        let touched = want[3].as_f32().iter().filter(|v| **v != 0.0).count();
        println!(
            "u={u} C={c} K={k}: labels differ {lab}, V_voxel err {ev:e}, V_gauss err {eg:e}, {touched} V_gauss values non-zero"
        );
        assert!(touched > 0, "u={u}: the Gaussians must reach some voxels");
        assert_eq!(lab, 0, "u={u}: labels differ");
        assert!(
            ev <= 1e-5 * want[2].max_abs().max(1.0),
            "u={u}: V_voxel error {ev}"
        );
        assert!(
            eg <= 1e-5 * want[3].max_abs().max(1.0),
            "u={u}: V_gauss error {eg}"
        );
        // The features staged in the scratch texture in x-slabs of 5 slices (of the
        // 9: at least two slabs, each a staging and a head launch after the binning),
        // and read from storage: the same bytes as in one slab.
        let slice = c * 7 * 4;
        for floats in [5 * slice, 0] {
            let (op, ins) = common::head_case_staged(c, k, [4.0, 3.0, 2.0], u, floats);
            if floats > 0 {
                let n = common::dispatches(common::ctx(), op.clone(), &ins);
                assert!(n >= 5, "u={u}: {n} dispatches");
            }
            let (other, _) = common::run_node_outputs(common::ctx(), op, &ins, 4);
            for (o, (a, b)) in other.iter().zip(&got).enumerate() {
                assert_eq!(a, b, "u={u}: output {o} with {floats} staged floats");
            }
        }
    }
}
