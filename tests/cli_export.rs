//! `sphere export` of a voxel .label to .npy and .ply.

use std::process::Command;

use sphere::data::export::{read_npy, read_ply};

#[test]
fn export_label_to_npy_and_ply() {
    let dir = tempfile::tempdir().unwrap();
    let n = 256 * 256 * 32;
    // Raw ids: car (10 -> class 1) at 3 voxels, road (40 -> 9) at 2, outlier (1 -> 0) at 1.
    let mut raw = vec![0u16; n];
    for i in [0usize, 5, 70_000] {
        raw[i] = 10;
    }
    raw[100] = 40;
    raw[n - 1] = 40;
    raw[7] = 1;
    let label = dir.path().join("000000.label");
    std::fs::write(&label, bytemuck::cast_slice(&raw)).unwrap();
    let (npy, ply) = (dir.path().join("x.npy"), dir.path().join("x.ply"));
    let out = Command::new(env!("CARGO_BIN_EXE_sphere"))
        .args([
            "export",
            label.to_str().unwrap(),
            "--npy",
            npy.to_str().unwrap(),
            "--ply",
            ply.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (shape, classes) = read_npy(&npy).unwrap();
    assert_eq!(shape, vec![256, 256, 32]);
    assert_eq!(
        (
            classes[0],
            classes[5],
            classes[70_000],
            classes[100],
            classes[n - 1],
            classes[7]
        ),
        (1, 1, 1, 9, 9, 0)
    );
    assert_eq!(classes.iter().filter(|&&c| c != 0).count(), 5);
    let voxels = read_ply(&ply).unwrap();
    assert_eq!(voxels.vertices.len(), 5);

    // A truncated file is an error naming it.
    std::fs::write(&label, [0u8; 10]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sphere"))
        .args([
            "export",
            label.to_str().unwrap(),
            "--npy",
            npy.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("000000.label"), "{err}");
}
