//! The library entry point: load a config and weights once, then complete frames.
//!
//! Two graphs run per frame: the image encoder once per frame offset (its input size
//! is fixed by the config's crop), and the scene graph (lifting to labels). Both are
//! planned, compiled and uploaded once when the engine is built.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::build::Builder;
use super::config::Config;
use super::frame::{occupancy, projection_tensor, FrameInput};
use super::weights::{Weights, WeightsError};
use super::{image, lift, phe, sgi, tpv, voxel};
use crate::backend::Backend;
use crate::graph::profile::Profile;
use crate::graph::{Executor, Graph, GraphError, ValueId};
use crate::ops::gaussian::GAUSSIAN_LEN;
use crate::ops::image::pack_rgb;
use crate::tensor::{DType, HostTensor, TensorData};

#[derive(Debug, Error)]
pub enum EngineError {
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("bad frame input: {0}")]
    Input(String),
}

impl EngineError {
    /// Whether the device was lost: nothing more can run on this engine (a run over
    /// many frames stops instead of failing each of them).
    pub fn is_device_lost(&self) -> bool {
        matches!(
            self,
            EngineError::Graph(GraphError::Gpu(crate::gpu::GpuError::DeviceLost(_)))
        )
    }
}

/// Choices made when the engine is built.
#[derive(Clone, Copy, Debug)]
pub struct EngineOptions {
    /// Read back every stage tensor (SPEC names) with each prediction: for tests and
    /// debugging; costs memory (no buffer reuse across stages) and time.
    pub keep_stages: bool,
    /// Add the Gaussians' logits to the voxel head's (off: V_voxel alone, an ablation).
    pub with_gaussians: bool,
    /// Read back the class logits `V_SSC [N, Xo, Yo, Zo]` with each prediction
    /// ([`Prediction::logits`]). Two f32 tensors of that size must then fit the
    /// adapter's storage binding limit (small's 167 MB do not fit llvmpipe's 128 MiB;
    /// the cpu backend has no limit).
    pub keep_logits: bool,
    /// Keep the encoded features of the images (by their source file) that later
    /// frames' temporal windows read again: at most (largest past offset + 1) images,
    /// the same bytes as encoding them again (off: encode every view).
    pub reuse_images: bool,
    /// How activations are stored (SPEC §3): f32, or f16 with f32 arithmetic.
    pub precision: Precision,
}

/// The storage of activations (SPEC §3 "Numbers", §9 tolerances).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Precision {
    /// Everything f32.
    #[default]
    F32,
    /// Feature maps stored as f16 (half the memory and bandwidth), all sums in f32;
    /// weights stay f32. Needs SHADER_F16 on a GPU adapter.
    F16,
}

impl Precision {
    /// The dtype feature maps are stored in.
    pub fn storage(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::F16 => DType::F16,
        }
    }
}

impl Default for EngineOptions {
    fn default() -> Self {
        Self {
            keep_stages: false,
            with_gaussians: true,
            keep_logits: false,
            precision: Precision::F32,
            reuse_images: true,
        }
    }
}

/// One frame's result.
#[derive(Clone, Debug, Default)]
pub struct Prediction {
    /// Class per output voxel, flat index `(x * Y + y) * Z + z`.
    pub labels: Vec<u8>,
    /// 1 where the feature voxel is inside the current camera view.
    pub fov_mask: Vec<u8>,
    /// Anchor flat indices (feature grid), by descending similarity.
    pub anchors: Vec<u32>,
    /// The similarity score `M_sim` of each anchor.
    pub anchor_scores: Vec<f32>,
    /// Per anchor: mean (3, feature voxel units), scale (3), rotation (w, x, y, z),
    /// opacity.
    pub gaussians: Vec<[f32; GAUSSIAN_LEN]>,
    /// Per anchor: the class of its SH semantics at its mean, `argmax_n F_exp[k, n, 0]`
    /// (only the degree-0 term is non-zero there), ties to the lower class.
    pub gaussian_classes: Vec<u8>,
    /// `V_SSC [N, Xo, Yo, Zo]` (f32) when `keep_logits`: V_voxel + V_gauss, or V_voxel
    /// alone without the Gaussians; the labels are its argmax over N.
    pub logits: Option<HostTensor>,
    /// Every stage tensor by SPEC name when `keep_stages` (F_img per offset as
    /// `F_img.{offset}`).
    pub stages: BTreeMap<String, HostTensor>,
}

/// `V_SSC = V_voxel + V_gauss` (V_voxel alone without the Gaussians) from the head's
/// logit outputs, the same f32 sum the head's argmax takes.
fn v_ssc(outputs: &[(String, HostTensor)], with_gaussians: bool) -> HostTensor {
    let get = |name: &str| {
        outputs
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t)
            .unwrap_or_else(|| panic!("the scene graph has no output {name}"))
    };
    let voxel = get("V_voxel");
    if !with_gaussians {
        return voxel.clone();
    }
    let sum = voxel
        .as_f32()
        .iter()
        .zip(get("V_gauss").as_f32())
        .map(|(a, b)| a + b)
        .collect();
    HostTensor::f32(&voxel.shape, sum)
}

/// `argmax_n F_exp[k, n * (L+1)^2]` per row k of `F_exp [K, N (L+1)^2]`.
fn gaussian_classes(f_exp: &HostTensor, classes: usize) -> Vec<u8> {
    let row = f_exp.shape[1];
    let per_class = row / classes.max(1);
    f_exp
        .as_f32()
        .chunks_exact(row)
        .map(|r| {
            let mut best = 0;
            for n in 1..classes {
                if r[n * per_class] > r[best * per_class] {
                    best = n;
                }
            }
            best as u8
        })
        .collect()
}

/// Completes frames with one model on one backend.
///
/// Build it once (weights checked, graphs planned, weights uploaded), then call
/// [`Engine::run`] per frame:
///
/// ```
/// use sphere::backend::Backend;
/// use sphere::model::random::random_weights;
/// use sphere::model::synthetic::synthetic_frame;
/// use sphere::model::{Config, Engine, EngineOptions};
///
/// let cfg = Config::named("tiny")?;
/// let weights = random_weights(&cfg, 1); // or Weights::read(path)?
/// // Backend::open(BackendChoice::Auto, &GpuOptions::default()) picks a GPU when there is one.
/// let mut engine = Engine::new(&Backend::Cpu, &cfg, &weights, EngineOptions::default())?;
/// let frame = synthetic_frame(&cfg, 0); // images, projections, points of one frame
/// let prediction = engine.run(&frame)?;
/// assert_eq!(prediction.labels.len(), 64 * 64 * 8); // the tiny output grid
/// assert_eq!(prediction.anchors.len(), cfg.anchors);
/// assert!(prediction.labels.iter().all(|&c| (c as usize) < cfg.classes));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Engine {
    pub config: Config,
    options: EngineOptions,
    image: Executor,
    image_input: ValueId,
    scene: Executor,
    features: ValueId,
    projections: ValueId,
    occupancy: Option<ValueId>,
    /// Names of the scene graph's outputs, in output order.
    outputs: Vec<String>,
    /// Per-node times of the last `run` (image encoder summed over its frames).
    last_profile: Option<Profile>,
    /// Encoded features (storage dtype) of recent source files, oldest first.
    image_cache: VecDeque<(PathBuf, HostTensor)>,
    /// Images the encoder has run on since the engine was built.
    images_encoded: u64,
}

/// f16 tensors (f16 storage) as f32, others as they are.
fn widened(t: HostTensor) -> HostTensor {
    if t.dtype() == DType::F16 {
        crate::ops::cast::cast_cpu(&t, DType::F32)
    } else {
        t
    }
}

fn to_u8(t: &HostTensor) -> Vec<u8> {
    match &t.data {
        TensorData::U32(v) => v.iter().map(|&x| x as u8).collect(),
        _ => panic!("expected a u32 tensor"),
    }
}

/// The scene graph's outputs by name: the fixed ones the prediction is made of, and
/// (with `keep_stages`) every output under its SPEC name.
struct SceneOutputs {
    labels: HostTensor,
    fov_mask: HostTensor,
    p_anc: HostTensor,
    gaussians: HostTensor,
    f_exp: HostTensor,
    m_sim: HostTensor,
    all: Vec<(String, HostTensor)>,
}

impl SceneOutputs {
    /// Names the executor's outputs (`names` in graph output order); `keep_all` keeps
    /// every output in `all` as well (the fixed ones are then copied).
    fn take(names: &[String], outs: Vec<HostTensor>, keep_all: bool) -> Self {
        let mut all: Vec<(String, HostTensor)> = names.iter().cloned().zip(outs).collect();
        let mut get = |name: &str| {
            let i = all
                .iter()
                .position(|(n, _)| n == name)
                .unwrap_or_else(|| panic!("the scene graph has no output {name}"));
            if keep_all {
                all[i].1.clone()
            } else {
                all.swap_remove(i).1
            }
        };
        Self {
            labels: get("labels"),
            fov_mask: get("fov_mask"),
            p_anc: get("P_anc"),
            gaussians: get("gaussians"),
            f_exp: get("F_exp"),
            m_sim: get("M_sim"),
            all,
        }
    }
}

/// The engine's two graphs before they meet a backend: the image encoder (input
/// `pixels`) and the scene graph (inputs `features`, `projections` and, with the depth
/// branch, `O`), whose outputs are named by `outputs`.
pub struct ModelGraphs {
    pub image: Graph,
    pub pixels: ValueId,
    pub scene: Graph,
    pub features: ValueId,
    pub projections: ValueId,
    pub occupancy: Option<ValueId>,
    /// Names of the scene graph's outputs, in output order.
    pub outputs: Vec<String>,
}

/// Checks the weights against `config` and builds the engine's graphs (what
/// [`Engine::new`] runs; tests inspect their launches without a device).
pub fn model_graphs(
    config: &Config,
    weights: &Weights,
    options: EngineOptions,
) -> Result<ModelGraphs, EngineError> {
    weights.check(config)?;
    let cfg = config;

    let mut g = Graph::new();
    let pixels = g.input("pixels", &[cfg.image_height, cfg.image_width], DType::U32);
    let mut b = Builder::new(&mut g, weights, options.precision.storage());
    let f_img = image::encoder(&mut b, cfg, pixels)?;
    g.output(f_img);
    let f_shape = g.value(f_img).shape.clone();
    let image = g;

    let mut g = Graph::new();
    let t = cfg.frames.len();
    let features = g.input(
        "features",
        &[t, f_shape[0], f_shape[1], f_shape[2]],
        options.precision.storage(),
    );
    let projections = g.input(
        "projections",
        &[t, crate::ops::lift::PROJ_STRIDE],
        DType::F32,
    );
    let [x, y, z] = cfg.feature_grid;
    let occupancy = cfg
        .depth_branch
        .then(|| g.input("O", &[1, x, y, z], DType::F32));
    let mut b = Builder::new(&mut g, weights, options.precision.storage());
    let (f_lift, fov) = lift::lift(&mut b, cfg, features, projections)?;
    let f3d = lift::fuse(&mut b, cfg, f_lift, occupancy)?;
    let planes = tpv::tpv_planes(&mut b, f3d)?;
    let f_voxel = voxel::voxel_branch(&mut b, f3d)?;
    let (f_fused, m_sim) = tpv::tpv_fuse(&mut b, cfg, planes, f_voxel, options.keep_stages)?;
    let (p_anc, f_anc, gaussians) = sgi::anchors_and_gaussians(&mut b, cfg, f_fused, m_sim)?;
    let labels = phe::head(
        &mut b,
        cfg,
        f_fused,
        f_anc,
        gaussians,
        options.with_gaussians,
        options.keep_stages || options.keep_logits,
    )?;
    let stages = std::mem::take(&mut b.stages);
    let mut outputs = Vec::new();
    // F_exp ([K, N (L+1)^2], small) gives each Gaussian's class and M_sim (one value
    // a feature voxel) each anchor's score, for the viewer.
    let f_exp = stages
        .iter()
        .find(|(n, _)| n == "F_exp")
        .map(|(_, v)| *v)
        .expect("the head records F_exp");
    // The outputs `SceneOutputs::take` reads by name.
    for (name, v) in [
        ("labels", labels),
        ("fov_mask", fov),
        ("P_anc", p_anc),
        ("gaussians", gaussians),
        ("F_exp", f_exp),
        ("M_sim", m_sim),
    ] {
        g.output(v);
        outputs.push(name.to_string());
    }
    if options.keep_logits && !options.keep_stages {
        for (name, v) in &stages {
            if name == "V_voxel" || name == "V_gauss" {
                g.output(*v);
                outputs.push(name.clone());
            }
        }
    }
    if options.keep_stages {
        for (name, v) in stages {
            if !g.outputs.contains(&v) {
                g.output(v);
                outputs.push(name);
            }
        }
    }
    Ok(ModelGraphs {
        image,
        pixels,
        scene: g,
        features,
        projections,
        occupancy,
        outputs,
    })
}

impl Engine {
    /// Checks the weights against `config`, builds both graphs on `backend`.
    pub fn new(
        backend: &Backend,
        config: &Config,
        weights: &Weights,
        options: EngineOptions,
    ) -> Result<Self, EngineError> {
        let graphs = model_graphs(config, weights, options)?;
        // The encoder's run is read back before the scene graph's starts (and the
        // reverse), so the two share their activation buffers on a GPU.
        let mut executors = backend.executors_sharing(vec![graphs.image, graphs.scene])?;
        let scene = executors.pop().expect("two executors");
        let image = executors.pop().expect("two executors");
        Ok(Self {
            config: config.clone(),
            options,
            image,
            image_input: graphs.pixels,
            scene,
            features: graphs.features,
            projections: graphs.projections,
            occupancy: graphs.occupancy,
            outputs: graphs.outputs,
            last_profile: None,
            image_cache: VecDeque::new(),
            images_encoded: 0,
        })
    }

    /// Image features `[C, Hf, Wf]` of one image (cropped to the config's size), f32.
    pub fn encode_image(
        &mut self,
        img: &crate::data::image::RgbImage,
    ) -> Result<HostTensor, EngineError> {
        self.encode_stored(img).map(widened)
    }

    /// [`Engine::encode_image`] in the storage dtype (f16 in the f16 mode).
    fn encode_stored(
        &mut self,
        img: &crate::data::image::RgbImage,
    ) -> Result<HostTensor, EngineError> {
        crate::gpu::context::pollster_or_ready(self.encode_stored_async(img))
    }

    async fn encode_stored_async(
        &mut self,
        img: &crate::data::image::RgbImage,
    ) -> Result<HostTensor, EngineError> {
        let (h, w) = (self.config.image_height, self.config.image_width);
        if (img.height as usize) < h || (img.width as usize) < w {
            return Err(EngineError::Input(format!(
                "image is {}x{} pixels, the config {:?} needs at least {w}x{h}",
                img.width, img.height, self.config.name
            )));
        }
        let mut crop = Vec::with_capacity(h * w * 3);
        for r in 0..h {
            let start = r * img.width as usize * 3;
            crop.extend_from_slice(&img.data[start..start + w * 3]);
        }
        let pixels = pack_rgb(w, h, &crop);
        Ok(self
            .image
            .run_async(&[(self.image_input, &pixels)])
            .await?
            .remove(0))
    }

    /// Completes one frame (blocking until the results are read back; in the browser
    /// await [`Engine::run_async`]).
    pub fn run(&mut self, frame: &FrameInput) -> Result<Prediction, EngineError> {
        crate::gpu::context::pollster_or_ready(self.run_async(frame))
    }

    /// [`Engine::run`] as a future that awaits each readback.
    pub async fn run_async(&mut self, frame: &FrameInput) -> Result<Prediction, EngineError> {
        let cfg = self.config.clone();
        if frame.views.len() != cfg.frames.len() {
            return Err(EngineError::Input(format!(
                "{} views given for the config's {} frame offsets",
                frame.views.len(),
                cfg.frames.len()
            )));
        }
        if frame.views[0].is_none() {
            return Err(EngineError::Input(
                "the current frame (offset 0) has no view".into(),
            ));
        }
        let mut stages = BTreeMap::new();
        let mut image_profile: Option<Profile> = None;
        let mut features: Option<Vec<u8>> = None;
        let mut per = 0;
        let mut shape = Vec::new();
        for (t, view) in frame.views.iter().enumerate() {
            let Some(view) = view else { continue };
            let cached = view.source.as_ref().and_then(|p| self.cached_image(p));
            let f = match cached {
                Some(f) => f,
                None => {
                    let f = self.encode_stored_async(&view.image).await?;
                    self.images_encoded += 1;
                    if let Some(p) = self.image.profile() {
                        match &mut image_profile {
                            None => image_profile = Some(p.clone()),
                            Some(acc) => acc.accumulate(p),
                        }
                    }
                    if let Some(path) = &view.source {
                        self.remember_image(path, &f);
                    }
                    f
                }
            };
            // Views stay in the storage dtype: the bytes are concatenated.
            let bytes = f.to_bytes();
            let buf = features.get_or_insert_with(|| {
                per = bytes.len();
                shape = f.shape.clone();
                vec![0; per * cfg.frames.len()]
            });
            buf[t * per..(t + 1) * per].copy_from_slice(&bytes);
            if self.options.keep_stages {
                stages.insert(format!("F_img.{}", cfg.frames[t]), widened(f));
            }
        }
        let features = HostTensor::from_bytes(
            &[cfg.frames.len(), shape[0], shape[1], shape[2]],
            self.options.precision.storage(),
            &features.expect("current view present"),
        );
        let projections = projection_tensor(&frame.views);
        let occ = occupancy(&cfg, frame.points.as_deref().unwrap_or(&[]));
        let mut inputs = vec![(self.features, &features), (self.projections, &projections)];
        if let Some(o) = self.occupancy {
            inputs.push((o, &occ));
        }
        let outs = self.scene.run_async(&inputs).await?;
        // Every view may have been reused (the same frame run again): then the
        // profile holds the scene graph's nodes alone.
        self.last_profile = self.scene.profile().map(|scene| {
            let mut p = image_profile.unwrap_or(Profile {
                nodes: Vec::new(),
                source: scene.source,
            });
            p.nodes.extend(scene.nodes.iter().cloned());
            p
        });
        if self.options.keep_stages {
            stages.insert("O".into(), occ.clone());
        }
        let named = SceneOutputs::take(&self.outputs, outs, self.options.keep_stages);
        let logits = self
            .options
            .keep_logits
            .then(|| v_ssc(&named.all, self.options.with_gaussians));
        let m_sim = named.m_sim.as_f32();
        let mut pred = Prediction {
            labels: to_u8(&named.labels),
            fov_mask: to_u8(&named.fov_mask),
            anchors: named.p_anc.as_u32().to_vec(),
            anchor_scores: named
                .p_anc
                .as_u32()
                .iter()
                .map(|&i| m_sim.get(i as usize).copied().unwrap_or(0.0))
                .collect(),
            gaussians: named
                .gaussians
                .as_f32()
                .chunks_exact(GAUSSIAN_LEN)
                .map(|c| c.try_into().expect("11 values"))
                .collect(),
            gaussian_classes: gaussian_classes(&named.f_exp, self.config.classes),
            logits,
            stages,
        };
        if self.options.keep_stages {
            for (name, t) in named.all {
                pred.stages.insert(name, widened(t));
            }
        }
        Ok(pred)
    }

    /// Images the encoder has run on since the engine was built (views whose source
    /// file was encoded within the window reuse those features and do not count).
    pub fn images_encoded(&self) -> u64 {
        self.images_encoded
    }

    /// Images kept for reuse: the span of the config's offsets, e.g. 13 for `full`'s
    /// 0, -3, .., -12, so that a sequence run in order encodes each image once.
    fn image_cache_capacity(&self) -> usize {
        if !self.options.reuse_images {
            return 0;
        }
        let oldest = self.config.frames.iter().copied().min().unwrap_or(0).min(0);
        (1 - oldest) as usize
    }

    fn cached_image(&self, path: &Path) -> Option<HostTensor> {
        self.image_cache
            .iter()
            .find(|(p, _)| p == path)
            .map(|(_, f)| f.clone())
    }

    fn remember_image(&mut self, path: &Path, f: &HostTensor) {
        let cap = self.image_cache_capacity();
        if cap == 0 {
            return;
        }
        while self.image_cache.len() >= cap {
            self.image_cache.pop_front();
        }
        self.image_cache.push_back((path.to_path_buf(), f.clone()));
    }

    /// Time each launch of the following runs too, into their profile's nodes
    /// (`Profile::kernels` sums them by kernel): GPU adapters, native builds.
    pub fn set_launch_timing(&mut self, on: bool) {
        self.image.set_launch_timing(on);
        self.scene.set_launch_timing(on);
    }

    /// Per-node times of the last `run`: the image encoder's nodes (summed over the
    /// frames it encoded), then the scene graph's.
    pub fn profile(&self) -> Option<&Profile> {
        self.last_profile.as_ref()
    }

    /// Device memory of both graphs: (planned activation bytes, naive activation
    /// bytes, weight bytes); None on the cpu backend. The two graphs share their
    /// activation buffers, so the planned bytes are those buffers', not the sum of
    /// both plans.
    pub fn memory(&self) -> Option<(u64, u64, u64)> {
        let (a, b) = (self.image.memory()?, self.scene.memory()?);
        let planned = match (&self.image, &self.scene) {
            (Executor::Gpu(i), Executor::Gpu(s)) if i.shares_buffers_with(s) => i.arena_bytes(),
            _ => a.0 + b.0,
        };
        Some((planned, a.1 + b.1, a.2 + b.2))
    }
}
