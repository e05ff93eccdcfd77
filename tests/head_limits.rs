//! The fused head at the `full` config's worst case on llvmpipe: all 1024 Gaussians in
//! one tile with 128 channels. llvmpipe silently ends an invocation's loops after 65535
//! iterations in all (see the SGM aggregation); the per-voxel loop over a tile's
//! Gaussians must stay correct there, so the result must equal the CPU reference.
mod common;

#[test]
fn head_with_1024_gaussians_in_one_tile_equals_the_reference() {
    let (c, k) = (128, 1024);
    // Every mean within half a voxel of one point: one tile holds them all.
    let (op, ins) = common::head_case(c, k, [0.5; 3]);
    let (got, want) = common::run_node_outputs(common::ctx(), op, &ins, 4);
    let err = got[3].max_abs_diff(&want[3]);
    let lab = got[0]
        .as_u32()
        .iter()
        .zip(want[0].as_u32())
        .filter(|(a, b)| a != b)
        .count();
    println!(
        "C={c} K={k}: V_gauss max abs err {err:e} (max {}), labels differ {lab}",
        want[3].max_abs()
    );
    assert!(
        err <= 1e-5 * want[3].max_abs().max(1.0),
        "V_gauss error {err}"
    );
    assert_eq!(lab, 0, "labels differ");
}
