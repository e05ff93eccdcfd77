//! `sphere demo`: the embedded model on the embedded held-out demo sequence, end to end
//! on the default adapter; and the engine's labels against the PyTorch reference's for
//! the same trained model (tests/fixtures/small, made by tools/reference/predict.py).

mod common;

use std::path::Path;
use std::process::Command;

use sphere::assets::{write_demo_dataset, DEFAULT_MODEL, DEMO_SEQUENCE};
use sphere::backend::Backend;
use sphere::input::{DatasetRoot, DepthSource, FrameLoader, JobFrame};
use sphere::model::{Engine, EngineOptions, Precision, Weights};

/// mIoU and SC IoU of the embedded model on demo frame 0 with its default depth source,
/// stereo (the source it was trained with): measured 24.58 and 51.11 (with the
/// simulated scans, `--depth velodyne`: 25.46 and 55.04, tests/cli_stereo.rs); the
/// floors sit just below.
const MIOU_FLOOR: f64 = 0.23;
const SC_IOU_FLOOR: f64 = 0.49;

#[test]
fn demo_runs_the_embedded_model_and_scores_above_the_floor() {
    assert!(
        DEFAULT_MODEL.is_some(),
        "the crate must embed assets/model/small.safetensors"
    );
    let tmp = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sphere"));
    cmd.args(["demo", "--out", tmp.path().to_str().unwrap()]);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    let out = cmd.output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    println!("{text}");
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("8 paths"),
        "stereo with the points settings: {text}"
    );
    common::assert_on_adapter(&text);
    let scores: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("scores.json")).unwrap()).unwrap();
    let (miou, sc) = (
        scores["miou"].as_f64().unwrap(),
        scores["sc_iou"].as_f64().unwrap(),
    );
    println!("demo mIoU {:.2}, SC IoU {:.2}", 100.0 * miou, 100.0 * sc);
    assert_eq!(
        scores["depth_source"], "stereo",
        "the default is camera-only"
    );
    assert_eq!(scores["lidar_assisted"], false);
    assert!(
        miou >= MIOU_FLOOR,
        "mIoU {miou} below the floor {MIOU_FLOOR}"
    );
    assert!(
        sc >= SC_IOU_FLOOR,
        "SC IoU {sc} below the floor {SC_IOU_FLOOR}"
    );
    for f in 0..3 {
        assert!(tmp
            .path()
            .join(format!("sequences/00/predictions/{f:06}.label"))
            .exists());
    }
    let png = sphere::data::image::read_rgb(&tmp.path().join("demo.png")).unwrap();
    let distinct: std::collections::BTreeSet<&[u8]> = png.data.chunks_exact(3).collect();
    assert!(
        distinct.len() > 8,
        "the picture looks blank: {} colours",
        distinct.len()
    );
}

/// Share of demo frame 0's labels equal to the PyTorch reference's for the trained
/// embedded model, with feature maps stored in `precision`.
fn share_equal_to_the_reference(precision: Precision) -> f64 {
    let want = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small/demo_000000_labels.bin"),
    )
    .unwrap();
    let weights = Weights::from_bytes(DEFAULT_MODEL.expect("embedded model"), "embedded").unwrap();
    let cfg = weights.config.clone().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    write_demo_dataset(tmp.path()).unwrap();
    // The simulated scans the model was trained with, as the reference ran it.
    let data = DatasetRoot::open(tmp.path(), None).unwrap();
    let mut loader = FrameLoader::new(&data, &cfg, DepthSource::Velodyne);
    let frame = loader
        .load(&JobFrame {
            sequence: DEMO_SEQUENCE.into(),
            frame: 0,
        })
        .unwrap();
    let options = EngineOptions {
        precision,
        ..Default::default()
    };
    let mut engine = Engine::new(
        &Backend::Gpu(common::ctx().clone()),
        &cfg,
        &weights,
        options,
    )
    .unwrap();
    let got = engine.run(&frame).unwrap().labels;
    assert_eq!(got.len(), want.len());
    let equal = got.iter().zip(&want).filter(|(a, b)| a == b).count();
    let share = equal as f64 / want.len() as f64;
    println!(
        "engine ({precision:?}) vs reference: {equal} of {} labels equal ({:.4} %)",
        want.len(),
        100.0 * share
    );
    share
}

#[test]
fn engine_labels_equal_the_reference_on_the_trained_model() {
    // SPEC §9: >= 99.99 % (measured: all 2,097,152 equal).
    let share = share_equal_to_the_reference(Precision::F32);
    assert!(share >= 0.9999, "only {:.4} % equal", 100.0 * share);
}

/// SPEC §9: with f16 storage, labels >= 99.9 % equal to the (f32) reference.
#[test]
fn f16_storage_labels_stay_within_the_spec_tolerance() {
    let share = share_equal_to_the_reference(Precision::F16);
    assert!(share >= 0.999, "only {:.4} % equal", 100.0 * share);
}
