//! The interactive viewer of `sphere view` (eframe / egui on wgpu). A 3D view of the
//! voxels with orbit (drag), pan (right or middle drag) and zoom (scroll); modes
//! prediction / ground truth / side by side / error; overlays: anchors, Gaussians at 1
//! or 3 sigma, FOV dimming, camera frustum; a legend with per-class toggles and counts;
//! the camera image with the prediction projected onto it, a bird's-eye view and height
//! slices; stepping through the frames of a sequence; a window screenshot button.
//!
//! The 3D pictures come from the same offscreen renderer as `sphere render`, on the
//! compute device; egui shows them as textures.
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use eframe::egui;

use super::bev::{birds_eye, height_slice, side_by_side};
use super::camera::OrbitCamera;
use super::frame::{FrameSource, ViewerFrame};
use super::picture::{camera_for, frame_layers};
use super::project::overlay_prediction;
use super::render::Renderer;
use super::scene::{class_counts, Mode, Overlays, VoxelStyle};
use crate::data::image::{write_rgb_png, RgbImage};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tab {
    Scene,
    Image,
    Bev,
    Slice,
}

/// The viewer window's state (an `eframe::App`).
pub struct App {
    src: FrameSource,
    _tmp: Option<tempfile::TempDir>,
    frames: Vec<u32>,
    index: usize,
    renderer: Renderer,
    frame: Option<ViewerFrame>,
    counts: (Vec<usize>, Vec<usize>),
    style: VoxelStyle,
    overlays: Overlays,
    camera: OrbitCamera,
    tab: Tab,
    slice_z: usize,
    texture: Option<(egui::TextureHandle, [usize; 2])>,
    dirty: bool,
    status: String,
    script: VecDeque<String>,
    warmup: u32,
    shot: Arc<Mutex<Option<String>>>,
    waiting_for_shot: bool,
}

impl App {
    /// A viewer on the frames of `src`, starting at frame `start` (the first frame when
    /// the sequence has no such frame); `script` runs one action a frame once the window
    /// is up. `tmp` is kept alive with the viewer (the demo data it shows).
    pub fn new(
        src: FrameSource,
        tmp: Option<tempfile::TempDir>,
        renderer: Renderer,
        start: u32,
        script: VecDeque<String>,
    ) -> Self {
        let frames = src.files.frames.clone();
        let index = frames.iter().position(|&f| f == start).unwrap_or(0);
        App {
            src,
            _tmp: tmp,
            frames,
            index,
            renderer,
            frame: None,
            counts: Default::default(),
            style: VoxelStyle::default(),
            overlays: Overlays::default(),
            camera: OrbitCamera::default_for(glam::Vec3::new(25.6, 0.0, -1.0), 51.2),
            tab: Tab::Scene,
            slice_z: 4,
            texture: None,
            dirty: true,
            status: String::new(),
            script,
            warmup: 3,
            shot: Arc::new(Mutex::new(None)),
            waiting_for_shot: false,
        }
    }

    /// Loads the current frame.
    pub fn load(&mut self) {
        let f = self.frames[self.index];
        self.status = format!("loading frame {f}…");
        match self.src.load(f) {
            Ok(fr) => {
                let n = self.src.map.num_classes();
                self.counts = (
                    fr.pred
                        .as_ref()
                        .map(|p| class_counts(p, n))
                        .unwrap_or_default(),
                    fr.gt
                        .as_ref()
                        .map(|g| class_counts(g, n))
                        .unwrap_or_default(),
                );
                if self.frame.is_none() {
                    self.camera = camera_for(&fr.grid, self.style.mode, false);
                }
                self.status = format!("sequence {} frame {f}", self.src.files.name);
                self.frame = Some(fr);
            }
            Err(e) => self.status = format!("frame {f}: {e}"),
        }
        self.dirty = true;
    }

    fn step(&mut self, by: i64) {
        let n = self.frames.len() as i64;
        let next = (self.index as i64 + by).rem_euclid(n) as usize;
        if next != self.index {
            self.index = next;
            self.load();
        }
    }

    fn picture(&self, size: [usize; 2]) -> Option<RgbImage> {
        let f = self.frame.as_ref()?;
        let dims = f.grid.dims;
        let labels = match self.style.mode {
            Mode::GroundTruth => f.gt.as_ref(),
            _ => f.pred.as_ref().or(f.gt.as_ref()),
        };
        match self.tab {
            Tab::Scene => {
                let layers = frame_layers(f, self.src.map, &self.style, &self.overlays);
                Some(self.renderer.render_image(
                    &self.camera,
                    &layers,
                    size[0].max(16) as u32,
                    size[1].max(16) as u32,
                ))
            }
            Tab::Image => {
                let (img, (calib, tr)) = (f.image.as_ref()?, f.calib.as_ref()?);
                Some(overlay_prediction(
                    img,
                    labels?,
                    &f.grid,
                    self.src.map,
                    calib,
                    tr,
                    0.6,
                ))
            }
            Tab::Bev | Tab::Slice => {
                let draw = |l: &Vec<u8>| {
                    if self.tab == Tab::Bev {
                        birds_eye(l, dims, self.src.map, 2)
                    } else {
                        height_slice(l, dims, self.src.map, self.slice_z, 2)
                    }
                };
                match (self.style.mode, f.pred.as_ref(), f.gt.as_ref()) {
                    (Mode::SideBySide, Some(p), Some(g)) => {
                        Some(side_by_side(&[draw(p), draw(g)], 16))
                    }
                    _ => labels.map(draw),
                }
            }
        }
    }

    fn run_script(&mut self, ctx: &egui::Context) {
        if self.warmup > 0 {
            self.warmup -= 1;
            ctx.request_repaint();
            return;
        }
        if self.waiting_for_shot {
            if self.shot.lock().expect("lock").is_some() {
                self.waiting_for_shot = false;
                let msg = self.shot.lock().expect("lock").take().unwrap_or_default();
                println!("{msg}");
            }
            ctx.request_repaint();
            return;
        }
        let Some(action) = self.script.pop_front() else {
            return;
        };
        let (verb, arg) = action.split_once('=').unwrap_or((action.as_str(), ""));
        match verb {
            "next" => self.step(1),
            "prev" => self.step(-1),
            "mode" => {
                if let Ok(m) = <Mode as clap::ValueEnum>::from_str(arg, true) {
                    self.style.mode = m;
                }
            }
            "tab" => {
                self.tab = match arg {
                    "image" => Tab::Image,
                    "bev" => Tab::Bev,
                    "slice" => Tab::Slice,
                    _ => Tab::Scene,
                }
            }
            "gaussians" => self.overlays.gaussians = !self.overlays.gaussians,
            "anchors" => self.overlays.anchors = !self.overlays.anchors,
            "fov" => self.style.dim_outside_fov = !self.style.dim_outside_fov,
            "frustum" => self.overlays.frustum = !self.overlays.frustum,
            "screenshot" => {
                self.screenshot(ctx, PathBuf::from(arg));
                self.waiting_for_shot = true;
            }
            "quit" => ctx.send_viewport_cmd(egui::ViewportCommand::Close),
            other => eprintln!("script: unknown action {other:?}"),
        }
        self.dirty = true;
        self.warmup = 2;
        ctx.request_repaint();
    }

    /// Saves the whole window (as drawn) to `path`.
    fn screenshot(&self, ctx: &egui::Context, path: PathBuf) {
        let done = self.shot.clone();
        ctx.request_screenshot(move |img| {
            let [w, h] = img.size;
            let data = img
                .pixels
                .iter()
                .flat_map(|c| [c.r(), c.g(), c.b()])
                .collect();
            let rgb = RgbImage {
                width: w as u32,
                height: h as u32,
                data,
            };
            let msg = match write_rgb_png(&path, &rgb) {
                Ok(()) => format!("screenshot {w}x{h} written to {}", path.display()),
                Err(e) => format!("screenshot failed: {e}"),
            };
            *done.lock().expect("lock") = Some(msg);
        });
        ctx.request_repaint();
    }

    fn side_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("sphere view");
        ui.label(&self.status);
        ui.horizontal(|ui| {
            if ui.button("< prev").clicked() {
                self.step(-1);
            }
            ui.label(format!("{} / {}", self.index + 1, self.frames.len()));
            if ui.button("next >").clicked() {
                self.step(1);
            }
        });
        ui.separator();
        let before = (
            self.style.clone(),
            self.overlays.clone(),
            self.tab,
            self.slice_z,
        );
        ui.label("view");
        ui.horizontal_wrapped(|ui| {
            for (t, name) in [
                (Tab::Scene, "3D"),
                (Tab::Image, "image"),
                (Tab::Bev, "bird's-eye"),
                (Tab::Slice, "height slice"),
            ] {
                ui.selectable_value(&mut self.tab, t, name);
            }
        });
        if self.tab == Tab::Slice {
            ui.add(egui::Slider::new(&mut self.slice_z, 0..=31).text("z"));
        }
        ui.label("mode");
        ui.horizontal_wrapped(|ui| {
            for (m, name) in [
                (Mode::Prediction, "prediction"),
                (Mode::GroundTruth, "ground truth"),
                (Mode::SideBySide, "side by side"),
                (Mode::Error, "error"),
            ] {
                ui.selectable_value(&mut self.style.mode, m, name);
            }
        });
        if self.style.mode == Mode::Error {
            ui.label("red: false positive, blue: false negative, yellow: wrong class");
        }
        ui.label("overlays");
        ui.checkbox(
            &mut self.overlays.anchors,
            "anchors (blue to red: similarity)",
        );
        ui.horizontal(|ui| {
            ui.checkbox(&mut self.overlays.gaussians, "Gaussians");
            ui.selectable_value(&mut self.overlays.sigma, 1.0, "1σ");
            ui.selectable_value(&mut self.overlays.sigma, 3.0, "3σ");
        });
        ui.checkbox(
            &mut self.style.dim_outside_fov,
            "dim outside the camera view",
        );
        ui.checkbox(&mut self.overlays.frustum, "camera frustum");
        ui.separator();
        ui.label("classes (prediction / ground truth voxels)");
        egui::ScrollArea::vertical()
            .max_height(360.0)
            .show(ui, |ui| {
                for c in 1..self.src.map.num_classes() as u8 {
                    let rgb = self.src.map.class_rgb(c).unwrap_or([0, 0, 0]);
                    let name = self.src.map.class_name(c).unwrap_or("?");
                    let p = self.counts.0.get(c as usize).copied().unwrap_or(0);
                    let g = self.counts.1.get(c as usize).copied().unwrap_or(0);
                    ui.horizontal(|ui| {
                        let mut shown = !self.style.hidden[c as usize];
                        let (swatch, _) =
                            ui.allocate_exact_size(egui::vec2(12.0, 12.0), egui::Sense::hover());
                        ui.painter().rect_filled(
                            swatch,
                            2.0,
                            egui::Color32::from_rgb(rgb[0], rgb[1], rgb[2]),
                        );
                        if ui.checkbox(&mut shown, name).changed() {
                            self.style.hidden[c as usize] = !shown;
                        }
                        ui.label(format!("{p} / {g}"));
                    });
                }
            });
        ui.separator();
        if ui.button("screenshot").clicked() {
            let n =
                (0..).find(|n| !PathBuf::from(format!("sphere-screenshot-{n:03}.png")).exists());
            let path = PathBuf::from(format!("sphere-screenshot-{:03}.png", n.unwrap_or(0)));
            self.screenshot(ui.ctx(), path);
        }
        if let Some(msg) = self.shot.lock().expect("lock").as_ref() {
            if !self.waiting_for_shot {
                ui.label(msg.clone());
            }
        }
        if before
            != (
                self.style.clone(),
                self.overlays.clone(),
                self.tab,
                self.slice_z,
            )
        {
            self.dirty = true;
        }
    }

    fn central(&mut self, ui: &mut egui::Ui) {
        let avail = ui.available_size();
        let size = [avail.x.max(16.0) as usize, avail.y.max(16.0) as usize];
        let stale = self.texture.as_ref().is_none_or(|(_, s)| *s != size);
        if self.dirty || (stale && self.tab == Tab::Scene) {
            if let Some(img) = self.picture(size) {
                let colour = egui::ColorImage::from_rgb(
                    [img.width as usize, img.height as usize],
                    &img.data,
                );
                let tex = ui
                    .ctx()
                    .load_texture("view", colour, egui::TextureOptions::LINEAR);
                self.texture = Some((tex, size));
            }
            self.dirty = false;
        }
        let Some((tex, _)) = &self.texture else {
            ui.label("nothing to show");
            return;
        };
        let img_size = tex.size_vec2();
        let scale = (avail.x / img_size.x).min(avail.y / img_size.y).min(1.0);
        let resp = ui.add(
            egui::Image::new(tex)
                .fit_to_exact_size(img_size * scale)
                .sense(egui::Sense::click_and_drag()),
        );
        if self.tab == Tab::Scene && drive_camera(&mut self.camera, &resp, ui) {
            self.dirty = true;
        }
        if self.dirty {
            ui.ctx().request_repaint();
        }
    }
}

/// Moves `camera` by the pointer on the 3D view's `resp`: drag orbits, right or middle
/// drag pans, scroll zooms. True when it moved (the view must be drawn again).
pub fn drive_camera(camera: &mut OrbitCamera, resp: &egui::Response, ui: &egui::Ui) -> bool {
    let mut moved = false;
    let d = resp.drag_delta();
    if d != egui::Vec2::ZERO {
        if resp.dragged_by(egui::PointerButton::Primary) {
            camera.orbit(d.x, d.y);
        } else {
            camera.pan(d.x, d.y);
        }
        moved = true;
    }
    if resp.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            camera.zoom(scroll / 50.0);
            moved = true;
        }
    }
    moved
}

impl eframe::App for App {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.run_script(&ctx);
        egui::Panel::left("controls")
            .resizable(true)
            .show(ui, |ui| self.side_panel(ui));
        egui::CentralPanel::default().show(ui, |ui| self.central(ui));
    }
}
