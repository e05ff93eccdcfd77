//! The page: an egui app on eframe's web runner. A toolbar (run a demo frame, download
//! the labels), the stage times and scores, and the 3D viewer of the result (modes
//! prediction / ground truth / side by side / error, anchors, Gaussians), drawn by the
//! native viewer's renderer into a texture on the page's WebGPU device, with no
//! readback. Frames run as futures on the page's event loop.

use std::cell::RefCell;
use std::rc::Rc;

use eframe::egui;
use sphere::data::SEMANTIC_KITTI;
use sphere::viewer::app::drive_camera;
use sphere::viewer::camera::OrbitCamera;
use sphere::viewer::picture::{camera_for, frame_layers};
use sphere::viewer::render::{Renderer, Shading};
use sphere::viewer::scene::{Mode, Overlays, VoxelStyle};

use crate::platform;
use crate::session::{demo_frame, dropped_frame, Completed, FrameFiles, Session, SessionError};

/// What the futures and the UI share.
#[derive(Default)]
struct Shared {
    busy: bool,
    status: String,
    result: Option<Rc<Completed>>,
    /// Wall-clock seconds of the last frame (stereo + network + readback).
    seconds: f64,
    /// Bumped when `result` changes.
    generation: u64,
}

/// URL options: `?autorun=N` runs demo frame N at start; `flat=1` draws flat colours.
pub struct PageOptions {
    pub autorun: Option<u32>,
    pub flat: bool,
    /// `stereo=0`: run without the stereo depth (an empty occupancy prior).
    pub no_stereo: bool,
}

/// The device the page asks for: storage bindings capped at 128 MiB, llvmpipe's limit,
/// so that large tensors split into the same row parts (the same launches) as the
/// native engine's on llvmpipe. SwiftShader offers 1 GiB; uncapped was not measured.
pub fn gpu_options() -> sphere::GpuOptions {
    sphere::GpuOptions {
        max_storage_binding: Some(128 << 20),
        ..Default::default()
    }
}

pub struct App {
    /// Taken out by the running frame's future (one frame at a time) and put back.
    session: Rc<RefCell<Option<Session>>>,
    shared: Rc<RefCell<Shared>>,
    renderer: Renderer,
    device: wgpu::Device,
    queue: wgpu::Queue,
    egui_renderer: std::sync::Arc<egui::mutex::RwLock<eframe::egui_wgpu::Renderer>>,
    texture: Option<(wgpu::Texture, egui::TextureId, [u32; 2])>,
    seen: u64,
    dirty: bool,
    style: VoxelStyle,
    overlays: Overlays,
    camera: OrbitCamera,
    demo: u32,
}

impl App {
    pub fn new(cc: &eframe::CreationContext<'_>, opts: PageOptions) -> Result<Self, String> {
        let rs = cc
            .wgpu_render_state
            .as_ref()
            .ok_or("eframe gave no wgpu render state")?;
        let ctx = sphere::gpu::GpuContext::from_device(
            rs.adapter.get_info(),
            rs.device.clone(),
            rs.queue.clone(),
            &gpu_options(),
        );
        let backend = sphere::backend::Backend::Gpu(std::sync::Arc::new(ctx));
        let session = Session::new(&backend).map_err(|e| e.to_string())?;
        let mut renderer = Renderer::new(&rs.device, &rs.queue, wgpu::TextureFormat::Rgba8Unorm);
        if opts.flat {
            renderer.shading = Shading::Flat;
        }
        let shared = Rc::new(RefCell::new(Shared {
            status: format!(
                "model {} on {}: press Run, or drop a frame's files here",
                session.config.name,
                session.backend_name()
            ),
            ..Default::default()
        }));
        let app = App {
            session: Rc::new(RefCell::new(Some(session))),
            shared,
            renderer,
            device: rs.device.clone(),
            queue: rs.queue.clone(),
            egui_renderer: rs.renderer.clone(),
            texture: None,
            seen: 0,
            dirty: true,
            style: VoxelStyle::default(),
            overlays: Overlays::default(),
            camera: OrbitCamera::default_for(glam::Vec3::new(25.6, 0.0, -1.0), 51.2),
            demo: opts.autorun.unwrap_or(0),
        };
        if let Some(f) = opts.autorun {
            let no_stereo = opts.no_stereo;
            app.start(cc.egui_ctx.clone(), async move {
                demo_frame(f).map(|mut files| {
                    if no_stereo {
                        files.right = None;
                    }
                    files
                })
            });
        }
        Ok(app)
    }

    /// Runs a frame as a future (after `files` has read its inputs); the UI shows
    /// "running" until it is done.
    fn start(
        &self,
        ctx: egui::Context,
        files: impl std::future::Future<Output = Result<FrameFiles, SessionError>> + 'static,
    ) {
        {
            let mut s = self.shared.borrow_mut();
            if s.busy {
                return;
            }
            s.busy = true;
            s.status = "reading the frame…".into();
        }
        let session = self.session.clone();
        let shared = self.shared.clone();
        platform::spawn(async move {
            let files = match files.await {
                Ok(f) => f,
                Err(e) => {
                    let mut s = shared.borrow_mut();
                    s.busy = false;
                    s.status = e.to_string();
                    platform::publish_error(&s.status);
                    ctx.request_repaint();
                    return;
                }
            };
            shared.borrow_mut().status = format!("running {}…", files.name);
            ctx.request_repaint();
            let t0 = platform::now_seconds();
            let Some(mut running) = session.borrow_mut().take() else {
                return;
            };
            let result = running.complete(&files).await;
            *session.borrow_mut() = Some(running);
            let seconds = platform::now_seconds() - t0;
            let mut s = shared.borrow_mut();
            s.busy = false;
            match result {
                Ok(done) => {
                    let scores = done.report.as_ref().map_or(String::new(), |r| {
                        format!(
                            ", mIoU {:.2}, SC IoU {:.2}",
                            100.0 * r.miou,
                            100.0 * r.sc_iou
                        )
                    });
                    s.status = format!(
                        "{} in {:.2} s (depth: {}){scores}",
                        done.name, seconds, done.depth
                    );
                    platform::publish(&done, seconds);
                    s.result = Some(Rc::new(done));
                    s.seconds = seconds;
                    s.generation += 1;
                }
                Err(e) => {
                    s.status = format!("{}: {e}", files.name);
                    platform::publish_error(&s.status);
                }
            }
            ctx.request_repaint();
        });
    }

    /// Draws the 3D view into the texture egui shows (no readback).
    fn draw_scene(&mut self, done: &Completed, size: [u32; 2]) -> egui::TextureId {
        let size = [size[0].max(16), size[1].max(16)];
        let resize = self.texture.as_ref().is_none_or(|(_, _, s)| *s != size);
        if resize {
            let texture = self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some("page 3D view"),
                size: wgpu::Extent3d {
                    width: size[0],
                    height: size[1],
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba8Unorm,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING,
                view_formats: &[],
            });
            let view = texture.create_view(&Default::default());
            let mut r = self.egui_renderer.write();
            let id = match &self.texture {
                Some((_, id, _)) => {
                    r.update_egui_texture_from_wgpu_texture(
                        &self.device,
                        &view,
                        wgpu::FilterMode::Linear,
                        *id,
                    );
                    *id
                }
                None => r.register_native_texture(&self.device, &view, wgpu::FilterMode::Linear),
            };
            self.texture = Some((texture, id, size));
            self.dirty = true;
        }
        let (texture, id, _) = self.texture.as_ref().expect("made above");
        if self.dirty {
            let layers = frame_layers(&done.view, &SEMANTIC_KITTI, &self.style, &self.overlays);
            let view = texture.create_view(&Default::default());
            let mut encoder = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("page 3D view"),
                });
            self.renderer.draw(
                &mut encoder,
                &view,
                (size[0], size[1]),
                &self.camera,
                &layers,
            );
            self.queue.submit([encoder.finish()]);
            self.dirty = false;
        }
        *id
    }
}

impl eframe::App for App {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = &ui.ctx().clone();
        // Dropped files: their bytes are read (asynchronously in the browser), then run.
        let dropped = ctx.input(|i| i.raw.dropped_files.clone());
        if !dropped.is_empty() {
            self.start(ctx.clone(), async move {
                let files = platform::read_dropped(&dropped).await?;
                dropped_frame(&files)
            });
        }
        let (busy, status, result, generation) = {
            let s = self.shared.borrow();
            (s.busy, s.status.clone(), s.result.clone(), s.generation)
        };
        if generation != self.seen {
            self.seen = generation;
            self.dirty = true;
            if let Some(done) = &result {
                if self.seen == 1 {
                    self.camera = camera_for(&done.view.grid, self.style.mode, false);
                }
            }
        }

        egui::Panel::top("bar").show(ui, |ui| {
            ui.horizontal_wrapped(|ui| {
                ui.heading("sphere");
                ui.label("SPHERE semantic scene completion on WebGPU");
                ui.separator();
                egui::ComboBox::from_id_salt("demo frame")
                    .selected_text(format!("demo frame {}", self.demo))
                    .show_ui(ui, |ui| {
                        for f in 0..3 {
                            ui.selectable_value(&mut self.demo, f, format!("demo frame {f}"));
                        }
                    });
                if ui.add_enabled(!busy, egui::Button::new("Run")).clicked() {
                    let f = self.demo;
                    self.start(ctx.clone(), async move { demo_frame(f) });
                }
                if let Some(done) = &result {
                    if ui.button("Download labels (.label)").clicked() {
                        platform::download("prediction.label", &done.label_file);
                    }
                }
                if busy {
                    ui.spinner();
                }
            });
            ui.label(status);
        });

        egui::Panel::left("options").show(ui, |ui| {
            let before = (self.style.clone(), self.overlays.clone());
            ui.label("Voxels");
            for (mode, name) in [
                (Mode::Prediction, "prediction"),
                (Mode::GroundTruth, "ground truth"),
                (Mode::SideBySide, "side by side"),
                (Mode::Error, "error"),
            ] {
                ui.radio_value(&mut self.style.mode, mode, name);
            }
            ui.separator();
            ui.checkbox(&mut self.overlays.anchors, "anchors");
            ui.checkbox(&mut self.overlays.gaussians, "Gaussians");
            if (self.style.clone(), self.overlays.clone()) != before {
                self.dirty = true;
            }
            if let Some(done) = &result {
                ui.separator();
                ui.label("Device time per stage");
                egui::Grid::new("stages").striped(true).show(ui, |ui| {
                    for (name, s) in &done.stages {
                        ui.label(*name);
                        ui.label(format!("{:.3} s", s));
                        ui.end_row();
                    }
                });
                if let Some(r) = &done.report {
                    ui.separator();
                    ui.label(format!("mIoU {:.2}", 100.0 * r.miou));
                    ui.label(format!("SC IoU {:.2}", 100.0 * r.sc_iou));
                    egui::Grid::new("classes").striped(true).show(ui, |ui| {
                        for c in &r.classes {
                            ui.label(c.name);
                            ui.label(format!("{:.1}", 100.0 * c.iou));
                            ui.end_row();
                        }
                    });
                }
            }
        });

        egui::CentralPanel::default().show(ui, |ui| {
            let Some(done) = result else {
                ui.centered_and_justified(|ui| {
                    ui.label("Run a demo frame, or drop image_2 (and image_3) PNGs with calib.txt");
                });
                return;
            };
            let avail = ui.available_size();
            let ppp = ctx.pixels_per_point();
            let size = [(avail.x * ppp) as u32, (avail.y * ppp) as u32];
            let id = self.draw_scene(&done, size);
            let response =
                ui.add(egui::Image::new((id, avail)).sense(egui::Sense::click_and_drag()));
            if drive_camera(&mut self.camera, &response, ui) {
                self.dirty = true;
            }
        });
    }
}
