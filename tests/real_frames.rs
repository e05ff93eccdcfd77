//! The embedded model on the real SemanticKITTI samples in ../shared/data (00/000000 with
//! its LiDAR scan, 00/000005 and 08/000000 without depth) against the PyTorch reference
//! (tests/fixtures/variants/real_*, tools/reference/make_variant_goldens.py), on the GPU
//! and on the cpu backend:
//! - labels >= 99.99 % equal (SPEC §9);
//! - anchors equal up to near-ties: real frames can have them (with an earlier embedded
//!   model, 08/000000's K-th and (K+1)-th scores were 1.2e-6 apart, relative), and the
//!   anchor set may differ only among scores within 1e-6 relative of the K-th (SPEC §9);
//! - the field-of-view mask equal to the reference's, voxel for voxel, and the same on
//!   both backends: voxels on the image border get one decision.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use sphere::assets::DEFAULT_MODEL;
use sphere::backend::Backend;
use sphere::input::{DatasetRoot, DepthSource, FrameLoader, JobFrame};
use sphere::model::{Engine, EngineOptions, Prediction, Weights};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/variants")
}

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/semantickitti")
}

/// The golden tensors of real_frames.safetensors (integers as u32, floats as f32).
fn golden() -> HashMap<String, (Vec<u32>, Vec<f32>)> {
    let bytes = std::fs::read(fixtures().join("real_frames.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| {
            let d = v.data();
            let t = match v.dtype() {
                safetensors::Dtype::F32 => (Vec::new(), bytemuck::pod_collect_to_vec(d)),
                safetensors::Dtype::U8 => (d.iter().map(|&x| x as u32).collect(), Vec::new()),
                safetensors::Dtype::I32 => (
                    bytemuck::pod_collect_to_vec::<u8, i32>(d)
                        .iter()
                        .map(|&x| x as u32)
                        .collect(),
                    Vec::new(),
                ),
                other => panic!("{n}: unexpected dtype {other:?}"),
            };
            (n, t)
        })
        .collect()
}

/// Anchors may differ from the reference's only where its score is within 1e-6
/// relative of its K-th score.
fn check_anchors(label: &str, got: &[u32], want: &[u32], scores: &[f32], index: &[u32]) {
    let k = want.len();
    let kth = scores[k - 1];
    let tol = 1e-6 * kth.abs();
    let score = |a: u32| {
        index
            .iter()
            .position(|&i| i == a)
            .map(|p| scores[p])
            .unwrap_or_else(|| panic!("{label}: anchor {a} not among the reference's top scores"))
    };
    let extra: Vec<u32> = got.iter().copied().filter(|a| !want.contains(a)).collect();
    for &a in &extra {
        assert!(
            score(a) >= kth - tol,
            "{label}: anchor {a} scores {} below the K-th {kth}",
            score(a)
        );
    }
    for &a in want.iter().filter(|a| !got.contains(a)) {
        assert!(
            score(a) <= kth + tol,
            "{label}: dropped anchor {a} scores {} above the K-th {kth}",
            score(a)
        );
    }
    // The order: by descending reference score, near-equal scores in either order.
    for w in got.windows(2) {
        assert!(
            score(w[0]) >= score(w[1]) - 1e-6 * score(w[1]).abs(),
            "{label}: anchors {} and {} out of order",
            w[0],
            w[1]
        );
    }
    println!(
        "{label}: {} of {k} anchors differ from the reference's (near-ties)",
        extra.len()
    );
}

#[test]
fn the_embedded_model_on_real_frames_equals_the_reference() {
    let weights = Weights::from_bytes(DEFAULT_MODEL.expect("embedded model"), "embedded").unwrap();
    let cfg = weights.config.clone().unwrap();
    let data = DatasetRoot::open(&shared(), None).unwrap();
    let golden = golden();
    let backends = [
        ("gpu", Backend::Gpu(common::ctx().clone())),
        ("cpu", Backend::Cpu),
    ];
    let mut engines: Vec<(&str, Engine)> = backends
        .iter()
        .map(|(n, b)| {
            (
                *n,
                Engine::new(b, &cfg, &weights, EngineOptions::default()).unwrap(),
            )
        })
        .collect();
    for (seq, frame) in [("00", 0u32), ("00", 5), ("08", 0)] {
        let name = format!("{seq}_{frame:06}");
        // The reference takes the scan where the sample has one (00/000000 only).
        let files = data.sequence(seq).unwrap();
        let depth = if files.velodyne.path(frame).exists() {
            DepthSource::Velodyne
        } else {
            DepthSource::None
        };
        let input = FrameLoader::new(&data, &cfg, depth)
            .load(&JobFrame {
                sequence: seq.into(),
                frame,
            })
            .unwrap();
        let want_labels = image::open(fixtures().join(format!("real_{name}_labels.png")))
            .unwrap()
            .to_luma8()
            .into_raw();
        let want_fov = &golden[&format!("{name}/fov_mask")].0;
        let mut fovs: Vec<Vec<u8>> = Vec::new();
        for (backend, engine) in engines.iter_mut() {
            let label = format!("{name} {backend}");
            let pred: Prediction = engine.run(&input).unwrap();
            let equal = pred
                .labels
                .iter()
                .zip(&want_labels)
                .filter(|(a, b)| a == b)
                .count();
            let share = equal as f64 / want_labels.len() as f64;
            println!(
                "{label}: {equal}/{} labels equal ({:.4} %)",
                want_labels.len(),
                100.0 * share
            );
            assert!(
                share >= 0.9999,
                "{label}: labels {:.4} % equal",
                100.0 * share
            );
            let fov: Vec<u32> = pred.fov_mask.iter().map(|&v| v as u32).collect();
            assert_eq!(
                &fov, want_fov,
                "{label}: fov mask differs from the reference's"
            );
            check_anchors(
                &label,
                &pred.anchors,
                &golden[&format!("{name}/P_anc")].0,
                &golden[&format!("{name}/top/scores")].1,
                &golden[&format!("{name}/top/index")].0,
            );
            fovs.push(pred.fov_mask.clone());
        }
        assert_eq!(fovs[0], fovs[1], "{name}: gpu and cpu fov masks differ");
    }
}
