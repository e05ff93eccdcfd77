//! The complete forward pass against the PyTorch goldens of tests/fixtures/tiny,
//! stage by stage within SPEC §9, on the GPU (llvmpipe in CI) and the cpu backend.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sphere::backend::Backend;
use sphere::data::calib::Calib;
use sphere::data::image::read_rgb;
use sphere::data::points::read_points;
use sphere::data::poses::read_poses;
use sphere::model::frame::{p2, projections};
use sphere::model::{
    Config, Engine, EngineOptions, FrameInput, Precision, Prediction, Similarity, View, Weights,
};
use sphere::tensor::TensorData;
use sphere::HostTensor;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

/// A fixture stage file's tensors: floats as f32, integers as u32.
fn read_stages(name: &str) -> BTreeMap<String, HostTensor> {
    let bytes = std::fs::read(fixtures().join(name)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| {
            let d = v.data();
            let t = match v.dtype() {
                safetensors::Dtype::F32 => {
                    HostTensor::f32(v.shape(), bytemuck::pod_collect_to_vec(d))
                }
                safetensors::Dtype::U8 => {
                    HostTensor::u32(v.shape(), d.iter().map(|&x| x as u32).collect())
                }
                safetensors::Dtype::I32 => HostTensor::u32(
                    v.shape(),
                    bytemuck::pod_collect_to_vec::<u8, i32>(d)
                        .iter()
                        .map(|&x| x as u32)
                        .collect(),
                ),
                other => panic!("{n}: unexpected dtype {other:?}"),
            };
            (n, t)
        })
        .collect()
}

/// The fixture sequence's current frame (000001) with its past frame (000000).
fn fixture_frame(cfg: &Config) -> FrameInput {
    let seq = fixtures().join("sequence");
    let calib = Calib::read(&seq.join("calib.txt")).unwrap();
    let poses = read_poses(&seq.join("poses.txt")).unwrap();
    let mats = projections(cfg, &p2(&calib), &calib.tr().unwrap(), &poses, 1);
    let views = cfg
        .frames
        .iter()
        .zip(mats)
        .map(|(&off, m)| {
            m.map(|projection| View {
                image: read_rgb(&seq.join(format!("image_2/{:06}.png", 1 + off))).unwrap(),
                projection,
                source: None,
            })
        })
        .collect();
    let points = read_points(&seq.join("velodyne/000001.bin")).unwrap();
    FrameInput {
        views,
        points: Some(points),
    }
}

fn load(similarity: Similarity) -> (Config, Weights) {
    let weights = Weights::read(&fixtures().join("weights.safetensors")).unwrap();
    let mut cfg = weights
        .config
        .clone()
        .expect("fixture weights carry their config");
    assert_eq!(
        cfg,
        Config::named("tiny").unwrap(),
        "fixture config = assets/configs/tiny.json"
    );
    cfg.similarity = similarity;
    (cfg, weights)
}

fn run(backend: &Backend, similarity: Similarity) -> Prediction {
    let (cfg, weights) = load(similarity);
    let options = EngineOptions {
        keep_stages: true,
        ..Default::default()
    };
    let mut engine = Engine::new(backend, &cfg, &weights, options).unwrap();
    engine.run(&fixture_frame(&cfg)).unwrap()
}

/// Columns `from..to` of a `[K, 11]` Gaussian tensor.
fn columns(t: &HostTensor, from: usize, to: usize) -> HostTensor {
    let k = t.shape[0];
    let v: Vec<f32> = t
        .as_f32()
        .chunks_exact(11)
        .flat_map(|r| r[from..to].to_vec())
        .collect();
    if to - from == 1 {
        HostTensor::f32(&[k], v)
    } else {
        HostTensor::f32(&[k, to - from], v)
    }
}

fn sum(a: &HostTensor, b: &HostTensor) -> HostTensor {
    HostTensor::f32(
        &a.shape,
        a.as_f32()
            .iter()
            .zip(b.as_f32())
            .map(|(x, y)| x + y)
            .collect(),
    )
}

/// Compares every stage; returns the worst ratio error / tolerance.
fn compare(label: &str, got: &Prediction, golden: &BTreeMap<String, HostTensor>) -> f32 {
    let mut engine = got.stages.clone();
    let g = engine.remove("gaussians").unwrap();
    engine.insert("G_mean".into(), columns(&g, 0, 3));
    engine.insert("G_scale".into(), columns(&g, 3, 6));
    engine.insert("G_rot".into(), columns(&g, 6, 10));
    engine.insert("G_opacity".into(), columns(&g, 10, 11));
    let mut golden = golden.clone();
    if let (Some(v), Some(t)) = (golden.get("F_voxel"), golden.get("F_tpv")) {
        golden.insert("F_fused".into(), sum(v, t));
    }
    let mut worst = 0.0f32;
    let mut checked = 0;
    for (name, want) in &golden {
        let Some(have) = engine.get(name) else {
            assert!(
                name == "lift_count",
                "{label}: the engine does not produce stage {name}"
            );
            continue;
        };
        checked += 1;
        let have = if have.shape != want.shape && have.len() == want.len() {
            HostTensor {
                shape: want.shape.clone(),
                data: have.data.clone(),
            }
        } else {
            have.clone()
        };
        assert_eq!(have.shape, want.shape, "{label}: {name} shape");
        match &want.data {
            TensorData::U32(w) => {
                let h = have.as_u32();
                let equal = h.iter().zip(w).filter(|(a, b)| a == b).count();
                let share = equal as f64 / w.len() as f64;
                println!(
                    "{label}: {name:<10} {:?} {equal}/{} equal ({:.4} %)",
                    want.shape,
                    w.len(),
                    100.0 * share
                );
                if name == "labels" {
                    assert!(
                        share >= 0.9999,
                        "{label}: labels {:.4} % equal < 99.99 %",
                        100.0 * share
                    );
                } else {
                    assert_eq!(h, &w[..], "{label}: {name} differs");
                }
            }
            _ => {
                let err = have.max_abs_diff(want);
                let tol = 1e-4 + 1e-3 * want.max_abs();
                println!(
                    "{label}: {name:<10} {:?} max abs error {err:.3e} (tolerance {tol:.3e})",
                    want.shape
                );
                assert!(err <= tol, "{label}: {name} max abs error {err} > {tol}");
                worst = worst.max(err / tol);
            }
        }
    }
    assert!(checked >= 10, "{label}: only {checked} stages compared");
    worst
}

fn gpu() -> Backend {
    Backend::Gpu(common::ctx().clone())
}

#[test]
fn gpu_matches_the_reference_stage_by_stage() {
    let pred = run(&gpu(), Similarity::Cosine);
    compare("gpu cosine", &pred, &read_stages("stages.safetensors"));
}

#[test]
fn gpu_matches_the_reference_with_dot_similarity() {
    let pred = run(&gpu(), Similarity::Dot);
    compare("gpu dot", &pred, &read_stages("stages_dot.safetensors"));
}

#[test]
fn cpu_backend_matches_the_reference_stage_by_stage() {
    let pred = run(&Backend::Cpu, Similarity::Cosine);
    compare("cpu cosine", &pred, &read_stages("stages.safetensors"));
    let pred = run(&Backend::Cpu, Similarity::Dot);
    compare("cpu dot", &pred, &read_stages("stages_dot.safetensors"));
}

#[test]
fn two_runs_give_identical_label_and_logit_bytes() {
    let (cfg, weights) = load(Similarity::Cosine);
    let options = EngineOptions {
        keep_stages: true,
        ..Default::default()
    };
    let mut engine = Engine::new(&gpu(), &cfg, &weights, options).unwrap();
    let frame = fixture_frame(&cfg);
    let a = engine.run(&frame).unwrap();
    let b = engine.run(&frame).unwrap();
    assert_eq!(a.labels, b.labels);
    let v_ssc = |p: &Prediction| sum(&p.stages["V_voxel"], &p.stages["V_gauss"]).to_bytes();
    assert_eq!(v_ssc(&a), v_ssc(&b));
    assert_eq!(a.anchors, b.anchors);
    // A fresh engine gives the same bytes too.
    let mut again = Engine::new(&gpu(), &cfg, &weights, options).unwrap();
    assert_eq!(v_ssc(&again.run(&frame).unwrap()), v_ssc(&a));
}

#[test]
fn keep_logits_reads_back_v_ssc_and_leaves_the_labels_alone() {
    let (cfg, weights) = load(Similarity::Cosine);
    let frame = fixture_frame(&cfg);
    for backend in [gpu(), Backend::Cpu] {
        let run = |options: EngineOptions| {
            let mut engine = Engine::new(&backend, &cfg, &weights, options).unwrap();
            engine.run(&frame).unwrap()
        };
        let plain = run(EngineOptions::default());
        assert!(plain.logits.is_none());
        let with = run(EngineOptions {
            keep_logits: true,
            ..Default::default()
        });
        let staged = run(EngineOptions {
            keep_stages: true,
            ..Default::default()
        });
        assert_eq!(with.labels, plain.labels);
        assert_eq!(with.anchors, plain.anchors);
        let logits = with.logits.as_ref().expect("asked for");
        let [x, y, z] = cfg.output_grid;
        assert_eq!(logits.shape, vec![cfg.classes, x, y, z]);
        // The same bytes as the stage tensors' sum, and the labels are its argmax.
        let v_ssc = sum(&staged.stages["V_voxel"], &staged.stages["V_gauss"]);
        assert_eq!(logits.to_bytes(), v_ssc.to_bytes());
        let v = logits.as_f32();
        let voxels = x * y * z;
        for (i, &label) in with.labels.iter().enumerate() {
            let best = (0..cfg.classes).fold(0, |b, n| {
                if v[n * voxels + i] > v[b * voxels + i] {
                    n
                } else {
                    b
                }
            });
            assert_eq!(label as usize, best, "voxel {i}");
        }
        // Without the Gaussians the logits are V_voxel alone.
        let voxel_only = run(EngineOptions {
            keep_logits: true,
            with_gaussians: false,
            ..Default::default()
        });
        assert_eq!(
            voxel_only.logits.unwrap().to_bytes(),
            staged.stages["V_voxel"].to_bytes()
        );
    }
}

/// Share of equal labels, printed.
fn label_share(label: &str, got: &[u8], want: &[u32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let equal = got
        .iter()
        .zip(want)
        .filter(|(a, b)| **a as u32 == **b)
        .count();
    let share = equal as f64 / want.len() as f64;
    println!(
        "{label}: {equal}/{} labels equal ({:.4} %)",
        want.len(),
        100.0 * share
    );
    share
}

/// f16 storage on the tiny fixture, on the GPU and on the cpu backend (which rounds the
/// same tensors to f16 in its references). The random weights leave many voxels with
/// near-tied class logits: a rounding step in a few elements flips ~0.1 % of the labels
/// (GPU vs cpu f16), and f16 against the f32 reference flips 0.2 %. SPEC §9's f16 bound
/// (99.9 %) is held on the trained model (tests/cli_demo.rs); here the floor is 99.5 %.
#[test]
fn f16_storage_on_gpu_and_cpu_stays_near_the_reference() {
    let golden = read_stages("stages.safetensors");
    let want = golden["labels"].as_u32();
    let (cfg, weights) = load(Similarity::Cosine);
    let options = EngineOptions {
        precision: Precision::F16,
        ..Default::default()
    };
    let mut preds = Vec::new();
    for (name, backend) in [("gpu", gpu()), ("cpu", Backend::Cpu)] {
        let mut engine = Engine::new(&backend, &cfg, &weights, options).unwrap();
        let pred = engine.run(&fixture_frame(&cfg)).unwrap();
        let anchors: std::collections::BTreeSet<u32> = pred.anchors.iter().copied().collect();
        let same = golden["P_anc"]
            .as_u32()
            .iter()
            .filter(|a| anchors.contains(a))
            .count();
        println!(
            "{name} f16: {same}/{} anchors as the reference's",
            anchors.len()
        );
        let share = label_share(&format!("{name} f16 vs reference"), &pred.labels, want);
        assert!(
            share >= 0.995,
            "{name} f16: labels {:.4} % equal",
            100.0 * share
        );
        preds.push(pred);
    }
    let gpu_labels: Vec<u32> = preds[0].labels.iter().map(|&l| l as u32).collect();
    let share = label_share("gpu f16 vs cpu f16", &preds[1].labels, &gpu_labels);
    assert!(
        share >= 0.995,
        "gpu and cpu f16: {:.4} % equal",
        100.0 * share
    );
}

/// f16 storage, stage by stage against the f32 reference, within the f16 bound
/// `F16_ATOL + F16_RTOL * max|ref|` (15x SPEC §9's f32 rtol: f16 keeps 11 significant
/// bits, and roundings compound through ~30 layers; measured worst 8.5e-3 relative, in
/// V_voxel). The anchor-ordered stages (F_anc, G_*, F_exp) are compared row by row for
/// the anchors both runs chose, matched by voxel index: f16 may reorder near-tied scores.
const F16_ATOL: f32 = 1e-3;
const F16_RTOL: f32 = 1.5e-2;

#[test]
fn f16_storage_stages_stay_within_the_f16_bound() {
    let golden = read_stages("stages.safetensors");
    let (cfg, weights) = load(Similarity::Cosine);
    let k = cfg.anchors;
    let want_anchors = golden["P_anc"].as_u32().to_vec();
    for (name, backend) in [("gpu", gpu()), ("cpu", Backend::Cpu)] {
        let options = EngineOptions {
            precision: Precision::F16,
            keep_stages: true,
            ..Default::default()
        };
        let mut engine = Engine::new(&backend, &cfg, &weights, options).unwrap();
        let pred = engine.run(&fixture_frame(&cfg)).unwrap();
        let mut stages = pred.stages.clone();
        let g = stages.remove("gaussians").unwrap();
        for (n, (a, b)) in [
            ("G_mean", (0, 3)),
            ("G_scale", (3, 6)),
            ("G_rot", (6, 10)),
            ("G_opacity", (10, 11)),
        ] {
            stages.insert(n.into(), columns(&g, a, b));
        }
        // Reference row of each engine anchor, where the reference chose it too.
        let rows: Vec<Option<usize>> = pred
            .anchors
            .iter()
            .map(|a| want_anchors.iter().position(|w| w == a))
            .collect();
        let shared = rows.iter().flatten().count();
        println!("{name} f16: {shared}/{k} anchors shared with the reference");
        assert!(
            shared * 10 >= k * 9,
            "{name} f16: only {shared} of {k} anchors shared"
        );
        let mut checked = 0;
        for (n, want) in &golden {
            let TensorData::F32(w) = &want.data else {
                continue;
            };
            let have = stages
                .get(n)
                .unwrap_or_else(|| panic!("{name}: no stage {n}"));
            let h = have.as_f32();
            assert_eq!(h.len(), w.len(), "{name}: {n} size");
            let anchor_ordered = n == "F_anc" || n == "F_exp" || n.starts_with("G_");
            let err = if anchor_ordered {
                let cols = w.len() / k;
                rows.iter()
                    .enumerate()
                    .filter_map(|(i, r)| r.map(|r| (i, r)))
                    .flat_map(|(i, r)| {
                        (0..cols).map(move |c| (h[i * cols + c] - w[r * cols + c]).abs())
                    })
                    .fold(0.0f32, f32::max)
            } else {
                h.iter()
                    .zip(w)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
            };
            let tol = F16_ATOL + F16_RTOL * want.max_abs();
            println!(
                "{name} f16: {n:<10} {:?} max abs error {err:.3e} (f16 bound {tol:.3e}){}",
                want.shape,
                if anchor_ordered {
                    ", shared anchors"
                } else {
                    ""
                }
            );
            assert!(err <= tol, "{name} f16: {n} max abs error {err} > {tol}");
            checked += 1;
        }
        assert!(checked >= 20, "{name}: only {checked} stages compared");
    }
}
