//! The SPHERE model: config, weights, and the network graph by stage (SPEC §4):
//! `image` (4.1), `lift` (4.2, 4.3), `voxel` and `tpv` (4.4), `sgi` (4.4 anchors and
//! Gaussians), `phe` (4.5), assembled by `engine`.

pub mod build;
pub mod config;
pub mod engine;
pub mod frame;
pub mod image;
pub mod lift;
pub mod phe;
pub mod random;
pub mod sgi;
pub mod stages;
pub mod synthetic;
pub mod tpv;
pub mod voxel;
pub mod weights;

pub use config::{Config, ConfigError, Similarity};
pub use engine::{Engine, EngineError, EngineOptions, Precision, Prediction};
pub use frame::{FrameInput, View};
pub use weights::{Weights, WeightsError};
