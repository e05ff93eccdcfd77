//! Weights files (SPEC §5): safetensors with module-path names, checked against the
//! config before anything is built, and BatchNorm folded into the preceding conv.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use half::f16;
use thiserror::Error;

use super::config::{Config, ConfigError};
use crate::tensor::HostTensor;

/// BatchNorm epsilon (SPEC §4).
pub const BN_EPS: f64 = 1e-5;

#[derive(Debug, Error)]
pub enum WeightsError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("{path}: tensor {name:?}: {message}")]
    Tensor {
        path: String,
        name: String,
        message: String,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// All tensors of a weights file, as f32.
#[derive(Clone, Debug)]
pub struct Weights {
    pub origin: String,
    tensors: HashMap<String, HostTensor>,
    /// The `sphere.config` metadata, when present.
    pub config: Option<Config>,
}

/// Names and shapes SPEC §5 requires for `cfg`.
pub fn expected_tensors(cfg: &Config) -> BTreeMap<String, Vec<usize>> {
    let mut m = BTreeMap::new();
    let mut put = |name: String, shape: Vec<usize>| {
        m.insert(name, shape);
    };
    fn bn(put: &mut impl FnMut(String, Vec<usize>), prefix: &str, c: usize) {
        for p in ["weight", "bias", "running_mean", "running_var"] {
            put(format!("{prefix}.{p}"), vec![c]);
        }
    }
    let (w, c, n) = (cfg.backbone_width, cfg.channels, cfg.classes);
    put("image.stem.conv.weight".into(), vec![w, 3, 7, 7]);
    bn(&mut put, "image.stem.bn", w);
    let mut cin = w;
    for (l, (&blocks, mult)) in cfg.backbone_blocks.iter().zip([1, 2, 4]).enumerate() {
        let width = w * mult;
        for b in 0..blocks {
            let p = format!("image.layer{}.{b}", l + 1);
            put(format!("{p}.conv1.weight"), vec![width, cin, 1, 1]);
            put(format!("{p}.conv2.weight"), vec![width, width, 3, 3]);
            put(format!("{p}.conv3.weight"), vec![width * 4, width, 1, 1]);
            bn(&mut put, &format!("{p}.bn1"), width);
            bn(&mut put, &format!("{p}.bn2"), width);
            bn(&mut put, &format!("{p}.bn3"), width * 4);
            if b == 0 {
                put(
                    format!("{p}.downsample.conv.weight"),
                    vec![width * 4, cin, 1, 1],
                );
                bn(&mut put, &format!("{p}.downsample.bn"), width * 4);
            }
            cin = width * 4;
        }
    }
    put("image.fpn.lateral.weight".into(), vec![c, cin, 1, 1]);
    put("image.fpn.lateral.bias".into(), vec![c]);
    put("image.fpn.out.weight".into(), vec![c, c, 3, 3]);
    put("image.fpn.out.bias".into(), vec![c]);
    let depth_c = if cfg.depth_branch {
        put("depth.conv1.weight".into(), vec![8, 1, 3, 3, 3]);
        put("depth.conv2.weight".into(), vec![8, 8, 3, 3, 3]);
        bn(&mut put, "depth.bn1", 8);
        bn(&mut put, "depth.bn2", 8);
        8
    } else {
        0
    };
    put("lift.fuse.weight".into(), vec![c, c + depth_c, 1, 1, 1]);
    put("lift.fuse.bias".into(), vec![c]);
    for blk in ["block1", "down1", "down2"] {
        put(format!("voxel.{blk}.conv1.weight"), vec![c, c, 3, 3, 3]);
        put(format!("voxel.{blk}.conv2.weight"), vec![c, c, 3, 3, 3]);
        bn(&mut put, &format!("voxel.{blk}.bn1"), c);
        bn(&mut put, &format!("voxel.{blk}.bn2"), c);
        if blk != "block1" {
            put(
                format!("voxel.{blk}.shortcut.conv.weight"),
                vec![c, c, 1, 1, 1],
            );
            bn(&mut put, &format!("voxel.{blk}.shortcut.bn"), c);
        }
    }
    for l in 0..3 {
        put(format!("voxel.lateral{l}.weight"), vec![c, c, 1, 1, 1]);
        put(format!("voxel.lateral{l}.bias"), vec![c]);
    }
    put("voxel.out.conv.weight".into(), vec![c, c, 3, 3, 3]);
    bn(&mut put, "voxel.out.bn", c);
    for p in ["xy", "yz", "zx"] {
        put(format!("tpv.{p}.conv1.weight"), vec![c, c, 3, 3]);
        put(format!("tpv.{p}.conv2.weight"), vec![c, c, 3, 3]);
        bn(&mut put, &format!("tpv.{p}.bn1"), c);
        bn(&mut put, &format!("tpv.{p}.bn2"), c);
    }
    put("tpv.weight.weight".into(), vec![3, c, 1, 1, 1]);
    put("tpv.weight.bias".into(), vec![3]);
    put("gs.fc1.weight".into(), vec![c, c]);
    put("gs.fc1.bias".into(), vec![c]);
    put("gs.fc2.weight".into(), vec![11, c]);
    put("gs.fc2.bias".into(), vec![11]);
    put("ssh.expand.weight".into(), vec![n * cfg.sh_coeffs(), c]);
    put("ssh.expand.bias".into(), vec![n * cfg.sh_coeffs()]);
    put("head.norm.weight".into(), vec![c]);
    put("head.norm.bias".into(), vec![c]);
    put("head.linear.weight".into(), vec![n, c]);
    put("head.linear.bias".into(), vec![n]);
    m
}

impl Weights {
    pub fn read(path: &Path) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path).map_err(|e| WeightsError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses a safetensors file; `origin` names it in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, WeightsError> {
        let file_err = |message: String| WeightsError::File {
            path: origin.to_string(),
            message,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| file_err(format!("not a safetensors file: {e}")))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| file_err(format!("bad safetensors header: {e}")))?;
        let config = match meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("sphere.config"))
        {
            Some(text) => Some(Config::parse(
                text,
                &format!("{origin} (sphere.config metadata)"),
            )?),
            None => None,
        };
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let tensor_err = |message: String| WeightsError::Tensor {
                path: origin.to_string(),
                name: name.clone(),
                message,
            };
            let data = view.data();
            let values: Vec<f32> = match view.dtype() {
                safetensors::Dtype::F32 => bytemuck::pod_collect_to_vec(data),
                safetensors::Dtype::F16 => bytemuck::pod_collect_to_vec::<u8, f16>(data)
                    .into_iter()
                    .map(f16::to_f32)
                    .collect(),
                other => {
                    return Err(tensor_err(format!(
                        "dtype {other:?} is not supported (use F32 or F16)"
                    )))
                }
            };
            if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
                return Err(tensor_err(format!(
                    "value {bad} is {} (not finite)",
                    values[bad]
                )));
            }
            tensors.insert(name.clone(), HostTensor::f32(view.shape(), values));
        }
        Ok(Self {
            origin: origin.to_string(),
            tensors,
            config,
        })
    }

    /// Checks names and shapes against `cfg`: a missing, extra or mis-shaped tensor
    /// is an error naming it.
    pub fn check(&self, cfg: &Config) -> Result<(), WeightsError> {
        let expected = expected_tensors(cfg);
        let err = |name: &str, message: String| WeightsError::Tensor {
            path: self.origin.clone(),
            name: name.to_string(),
            message,
        };
        for (name, shape) in &expected {
            match self.tensors.get(name) {
                None => {
                    return Err(err(
                        name,
                        format!("missing (config {:?} needs shape {shape:?})", cfg.name),
                    ))
                }
                Some(t) if &t.shape != shape => {
                    return Err(err(
                        name,
                        format!(
                            "has shape {:?}, config {:?} needs {shape:?}",
                            t.shape, cfg.name
                        ),
                    ))
                }
                _ => {}
            }
        }
        for (name, t) in &self.tensors {
            if name.ends_with(".running_var") {
                if let Some(v) = t.as_f32().iter().find(|v| **v < 0.0) {
                    return Err(err(name, format!("has a negative variance {v}")));
                }
            }
        }
        let mut extra: Vec<&String> = self
            .tensors
            .keys()
            .filter(|k| !expected.contains_key(*k))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(err(
                name,
                format!("is not part of config {:?} (SPEC §5 names)", cfg.name),
            ));
        }
        Ok(())
    }

    pub fn get(&self, name: &str) -> &HostTensor {
        self.tensors
            .get(name)
            .unwrap_or_else(|| panic!("weights were checked; {name} exists"))
    }

    pub fn values(&self, name: &str) -> Vec<f32> {
        self.get(name).as_f32().to_vec()
    }

    /// Conv weight `conv` with BatchNorm `bn` folded in: returns (weight, bias).
    /// `w' = w * g / sqrt(var + eps)`, `b' = beta - mean * g / sqrt(var + eps)`, in f64.
    pub fn conv_bn(&self, conv: &str, bn: &str) -> (HostTensor, Vec<f32>) {
        let w = self.get(conv);
        let gamma = self.get(&format!("{bn}.weight")).as_f32();
        let beta = self.get(&format!("{bn}.bias")).as_f32();
        let mean = self.get(&format!("{bn}.running_mean")).as_f32();
        let var = self.get(&format!("{bn}.running_var")).as_f32();
        let oc = w.shape[0];
        let per = w.len() / oc;
        let mut folded = Vec::with_capacity(w.len());
        let mut bias = Vec::with_capacity(oc);
        for o in 0..oc {
            let s = gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
            folded.extend(
                w.as_f32()[o * per..(o + 1) * per]
                    .iter()
                    .map(|&v| (v as f64 * s) as f32),
            );
            bias.push((beta[o] as f64 - mean[o] as f64 * s) as f32);
        }
        (HostTensor::f32(&w.shape, folded), bias)
    }

    /// Total number of values.
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.len()).sum()
    }

    /// Writes the weights as f32 safetensors with the `sphere.config` metadata of
    /// `cfg`, atomically.
    pub fn write(&self, path: &Path, cfg: &Config) -> Result<(), WeightsError> {
        let err = |message: String| WeightsError::File {
            path: path.display().to_string(),
            message,
        };
        let mut names: Vec<&String> = self.tensors.keys().collect();
        names.sort();
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = names
            .iter()
            .map(|n| {
                let t = &self.tensors[*n];
                ((*n).clone(), t.to_bytes(), t.shape.clone())
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(n, b, s)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| err(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut meta = HashMap::new();
        meta.insert("sphere.config".to_string(), cfg.to_json());
        meta.insert("sphere.format".to_string(), "1".to_string());
        let data = safetensors::serialize(views, Some(meta)).map_err(|e| err(e.to_string()))?;
        crate::data::write_atomic(path, &data).map_err(|e| err(e.to_string()))
    }

    /// Builds weights from tensors (tests and generated models).
    pub fn from_tensors(tensors: HashMap<String, HostTensor>, config: Option<Config>) -> Self {
        Self {
            origin: "(in memory)".into(),
            tensors,
            config,
        }
    }
}
