//! Model configurations (SPEC §2), the JSON files of assets/configs shared with the
//! PyTorch reference.

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The scene box of SPEC §1, metres: x forward, y left, z up.
pub const SCENE_SIZE: [f32; 3] = [51.2, 51.2, 6.4];
/// The scene box's corner in the LiDAR frame (SPEC §3).
pub const ORIGIN: [f32; 3] = [0.0, -25.6, -2.0];
/// Nominal stride of the image features (SPEC §4.2 sampling coordinates).
pub const IMAGE_STRIDE: f32 = 16.0;
/// Largest activation tensor a config may ask for, in bytes (a guard against absurd
/// configs before anything is allocated).
pub const MAX_TENSOR_BYTES: u64 = 16 << 30;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
}

/// Embedded copies of the three shipped configs.
pub const SHIPPED: &[(&str, &str)] = &[
    ("full", include_str!("../../assets/configs/full.json")),
    (
        "full-kitti360",
        include_str!("../../assets/configs/full-kitti360.json"),
    ),
    ("small", include_str!("../../assets/configs/small.json")),
    ("tiny", include_str!("../../assets/configs/tiny.json")),
];

/// Config fields a run may change without retraining (`--frames`, `--anchors`).
pub const RUNTIME_FIELDS: &[&str] = &["frames", "anchors"];

/// The similarity of SPEC §4.4.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Similarity {
    Cosine,
    Dot,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub name: String,
    pub image_height: usize,
    pub image_width: usize,
    pub backbone_blocks: [usize; 3],
    pub backbone_width: usize,
    pub channels: usize,
    pub feature_grid: [usize; 3],
    pub output_grid: [usize; 3],
    pub upsample: usize,
    pub anchors: usize,
    pub sh_degree: usize,
    pub classes: usize,
    pub frames: Vec<i64>,
    #[serde(default = "yes")]
    pub depth_branch: bool,
    #[serde(default = "cosine")]
    pub similarity: Similarity,
    #[serde(default = "one")]
    pub scale_max: f32,
}

fn yes() -> bool {
    true
}
fn cosine() -> Similarity {
    Similarity::Cosine
}
fn one() -> f32 {
    1.0
}

impl Config {
    /// A shipped config by name (`full`, `small`, `tiny`).
    pub fn named(name: &str) -> Result<Self, ConfigError> {
        let (_, text) =
            SHIPPED
                .iter()
                .find(|(n, _)| *n == name)
                .ok_or_else(|| ConfigError::Invalid {
                    path: name.to_string(),
                    message: format!(
                        "no shipped config named {name:?} (have: {})",
                        SHIPPED
                            .iter()
                            .map(|(n, _)| *n)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                })?;
        Self::parse(text, &format!("assets/configs/{name}.json"))
    }

    /// Reads a config file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Invalid {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates config JSON; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = serde_json::from_str(text).map_err(|e| ConfigError::Invalid {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Checks the fields against each other; errors name `origin`.
    fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |message: String| {
            Err(ConfigError::Invalid {
                path: origin.to_string(),
                message,
            })
        };
        let [x, y, z] = self.feature_grid;
        let u = self.upsample;
        if x == 0 || y == 0 || z == 0 || x % 4 != 0 || y % 4 != 0 || z % 4 != 0 {
            return bad(format!(
                "feature_grid {:?} must be positive multiples of 4",
                self.feature_grid
            ));
        }
        if u == 0 || self.output_grid != [x * u, y * u, z * u] {
            return bad(format!(
                "output_grid {:?} must be feature_grid {:?} x upsample {u}",
                self.output_grid, self.feature_grid
            ));
        }
        let vs = [
            SCENE_SIZE[0] / x as f32,
            SCENE_SIZE[1] / y as f32,
            SCENE_SIZE[2] / z as f32,
        ];
        if (vs[0] - vs[1]).abs() > 1e-5 || (vs[0] - vs[2]).abs() > 1e-5 {
            return bad(format!("feature voxels must be cubes, got {vs:?} m"));
        }
        if self.image_height < 32
            || self.image_width < 32
            || self.image_height > 8192
            || self.image_width > 8192
        {
            return bad(format!(
                "image {}x{} must be between 32 and 8192 pixels a side",
                self.image_height, self.image_width
            ));
        }
        if self.backbone_blocks.contains(&0) || self.backbone_width == 0 || self.channels == 0 {
            return bad("backbone_blocks, backbone_width and channels must be positive".into());
        }
        if self.sh_degree > 3 {
            return bad(format!("sh_degree {} must be 0..=3", self.sh_degree));
        }
        if !(2..=32).contains(&self.classes) {
            return bad(format!("classes {} must be 2..=32", self.classes));
        }
        if self.channels > 256 {
            return bad(format!("channels {} must be at most 256", self.channels));
        }
        let voxels = x * y * z;
        if self.anchors == 0 || self.anchors > voxels {
            return bad(format!("anchors {} must be 1..={voxels}", self.anchors));
        }
        if self.frames.first() != Some(&0) || self.frames.iter().skip(1).any(|&f| f >= 0) {
            return bad(format!(
                "frames {:?} must start with 0 followed by past offsets",
                self.frames
            ));
        }
        if !(self.scale_max > 0.0 && self.scale_max.is_finite()) {
            return bad(format!("scale_max {} must be positive", self.scale_max));
        }
        let biggest = (self.channels.max(self.classes) * voxels) as u64 * 4;
        if biggest > MAX_TENSOR_BYTES {
            return bad(format!(
                "a feature volume would take {biggest} bytes (limit {MAX_TENSOR_BYTES})"
            ));
        }
        Ok(())
    }

    /// Feature voxel size in metres.
    pub fn feature_voxel_size(&self) -> f32 {
        SCENE_SIZE[0] / self.feature_grid[0] as f32
    }

    /// Number of feature voxels.
    pub fn feature_voxels(&self) -> usize {
        self.feature_grid.iter().product()
    }

    /// Number of output voxels.
    pub fn output_voxels(&self) -> usize {
        self.output_grid.iter().product()
    }

    /// SH coefficients per class, (L + 1)^2.
    pub fn sh_coeffs(&self) -> usize {
        (self.sh_degree + 1) * (self.sh_degree + 1)
    }

    /// The fields in which `self` differs from `other`, leaving out `name` (a label)
    /// and the run-time overrides `frames` and `anchors` (RUNTIME_FIELDS).
    pub fn differing_fields(&self, other: &Config) -> Vec<String> {
        let (a, b) = (self.to_value(), other.to_value());
        a.as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| {
                k.as_str() != "name"
                    && !RUNTIME_FIELDS.contains(&k.as_str())
                    && b.get(k.as_str()) != Some(v)
            })
            .map(|(k, _)| k.clone())
            .collect()
    }

    /// The config as a JSON value.
    pub fn to_value(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("config serialises")
    }

    /// The JSON text (as stored in a weights file's metadata).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config serialises")
    }
}
