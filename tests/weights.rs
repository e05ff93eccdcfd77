//! Weights files (SPEC §5): a missing, extra, mis-shaped or non-finite tensor, a wrong
//! dtype, a bad config — each is an error naming the tensor or the file.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::Dtype;
use sphere::model::weights::expected_tensors;
use sphere::model::{Config, Weights};

fn fixture() -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny/weights.safetensors"),
    )
    .unwrap()
}

/// Re-serialises the fixture after `edit` changes its tensors (name -> (dtype, shape, bytes)).
fn edited(
    edit: impl FnOnce(&mut HashMap<String, (Dtype, Vec<usize>, Vec<u8>)>),
    metadata: Option<HashMap<String, String>>,
) -> Vec<u8> {
    let bytes = fixture();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut map: HashMap<String, (Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, (v.dtype(), v.shape().to_vec(), v.data().to_vec())))
        .collect();
    edit(&mut map);
    let views: Vec<(String, TensorView)> = map
        .iter()
        .map(|(n, (d, s, b))| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let meta = metadata.or_else(|| {
        let (_, m) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        m.metadata().clone()
    });
    safetensors::serialize(views, meta).unwrap()
}

fn check(bytes: &[u8]) -> Result<(), String> {
    let w = Weights::from_bytes(bytes, "model.safetensors").map_err(|e| e.to_string())?;
    let cfg = w.config.clone().unwrap();
    w.check(&cfg).map_err(|e| e.to_string())
}

#[test]
fn the_fixture_is_complete() {
    let w = Weights::from_bytes(&fixture(), "fixture").unwrap();
    let cfg = Config::named("tiny").unwrap();
    w.check(&cfg).unwrap();
    assert_eq!(
        w.parameter_count(),
        expected_tensors(&cfg)
            .values()
            .map(|s| s.iter().product::<usize>())
            .sum::<usize>()
    );
    // The full config needs different shapes: the tiny weights are rejected for it.
    let err = w
        .check(&Config::named("full").unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("\"gs.fc1.bias\": has shape [16], config \"full\" needs [128]"),
        "{err}"
    );
}

#[test]
fn missing_tensor() {
    let err = check(&edited(
        |m| {
            m.remove("voxel.down1.shortcut.bn.running_var");
        },
        None,
    ))
    .unwrap_err();
    assert!(
        err.contains("model.safetensors")
            && err.contains("\"voxel.down1.shortcut.bn.running_var\"")
            && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn extra_tensor() {
    let err = check(&edited(
        |m| {
            m.insert(
                "head.extra.weight".into(),
                (Dtype::F32, vec![2], vec![0; 8]),
            );
        },
        None,
    ))
    .unwrap_err();
    assert!(
        err.contains("\"head.extra.weight\"") && err.contains("is not part of config"),
        "{err}"
    );
}

#[test]
fn mis_shaped_tensor() {
    let err = check(&edited(
        |m| {
            let t = m.get_mut("gs.fc2.weight").unwrap();
            t.1 = vec![16, 11];
        },
        None,
    ))
    .unwrap_err();
    assert!(
        err.contains("\"gs.fc2.weight\"") && err.contains("[16, 11]") && err.contains("[11, 16]"),
        "{err}"
    );
}

#[test]
fn non_finite_values() {
    for (bad, word) in [(f32::NAN, "NaN"), (f32::INFINITY, "inf")] {
        let err = check(&edited(
            |m| {
                let t = m.get_mut("tpv.xy.conv1.weight").unwrap();
                t.2[8..12].copy_from_slice(&bad.to_le_bytes());
            },
            None,
        ))
        .unwrap_err();
        assert!(
            err.contains("\"tpv.xy.conv1.weight\"")
                && err.contains("value 2")
                && err.contains(word),
            "{err}"
        );
    }
}

#[test]
fn negative_variance_and_wrong_dtype() {
    let err = check(&edited(
        |m| {
            let t = m.get_mut("depth.bn1.running_var").unwrap();
            t.2[0..4].copy_from_slice(&(-1.0f32).to_le_bytes());
        },
        None,
    ))
    .unwrap_err();
    assert!(
        err.contains("\"depth.bn1.running_var\"") && err.contains("negative variance"),
        "{err}"
    );
    let err = check(&edited(
        |m| {
            let t = m.get_mut("head.norm.bias").unwrap();
            t.0 = Dtype::I32;
        },
        None,
    ))
    .unwrap_err();
    assert!(
        err.contains("\"head.norm.bias\"") && err.contains("I32"),
        "{err}"
    );
}

#[test]
fn bad_files_and_configs() {
    let err = Weights::from_bytes(b"garbage", "w.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("w.safetensors") && err.contains("not a safetensors file"),
        "{err}"
    );
    let mut meta = HashMap::new();
    meta.insert("sphere.config".to_string(), r#"{"name":"x"}"#.to_string());
    let err = Weights::from_bytes(&edited(|_| {}, Some(meta)), "w.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sphere.config") && err.contains("missing field"),
        "{err}"
    );
    // An absurd grid is refused before anything is allocated.
    let mut cfg = Config::named("tiny").unwrap();
    cfg.feature_grid = [4096, 4096, 512];
    cfg.output_grid = [8192, 8192, 1024];
    let err = Config::parse(&serde_json::to_string(&cfg).unwrap(), "huge.json")
        .unwrap_err()
        .to_string();
    assert!(err.contains("huge.json"), "{err}");
    let err = Config::parse(r#"{"name":"t","image_height":64,"image_width":192,"backbone_blocks":[1,1,1],"backbone_width":8,"channels":16,"feature_grid":[32,32,4],"output_grid":[64,64,4],"upsample":2,"anchors":32,"sh_degree":1,"classes":20,"frames":[0]}"#, "bad.json").unwrap_err().to_string();
    assert!(
        err.contains("bad.json") && err.contains("output_grid"),
        "{err}"
    );
}

#[test]
fn write_and_read_back() {
    let cfg = Config::named("tiny").unwrap();
    let w = sphere::model::random::random_weights(&cfg, 3);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("random.safetensors");
    w.write(&p, &cfg).unwrap();
    let back = Weights::read(&p).unwrap();
    assert_eq!(back.config.as_ref(), Some(&cfg));
    back.check(&cfg).unwrap();
    for name in expected_tensors(&cfg).keys() {
        assert_eq!(back.get(name), w.get(name), "{name}");
    }
}
