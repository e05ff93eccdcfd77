//! `sphere view`: the interactive viewer (eframe / egui on wgpu). A 3D view of the
//! voxels with orbit (drag), pan (right or middle drag) and zoom (scroll); modes
//! prediction / ground truth / side by side / error; overlays: anchors, Gaussians at 1
//! or 3 sigma, FOV dimming, camera frustum; a legend with per-class toggles and counts;
//! the camera image with the prediction projected onto it, a bird's-eye view and height
//! slices; stepping through the frames of a sequence; a window screenshot button.
//! The window itself is `sphere::viewer::app::App`; this is its command line.
use clap::Args;
use eframe::egui;

use sphere::backend::Backend;
use sphere::viewer::app::App;
use sphere::viewer::render::Renderer;

use super::render::FrameArgs;

#[derive(Args, Debug)]
pub struct ViewArgs {
    #[command(flatten)]
    pub frame: FrameArgs,
    /// Scripted actions, one a frame once the window is up (for tests and batch
    /// screenshots): next, prev, mode=prediction|ground-truth|side-by-side|error,
    /// tab=scene|image|bev|slice, gaussians, anchors, fov, frustum,
    /// screenshot=FILE.png (the whole window), quit.
    #[arg(long, value_delimiter = ',')]
    pub script: Vec<String>,
    /// Window size.
    #[arg(long, default_value_t = 1400)]
    pub width: u32,
    #[arg(long, default_value_t = 860)]
    pub height: u32,
}

pub fn run(args: &ViewArgs) -> anyhow::Result<()> {
    let backend = args.frame.backend.open()?;
    let ctx = match &backend {
        Backend::Gpu(ctx) => ctx.clone(),
        Backend::Cpu => anyhow::bail!("the viewer needs a GPU adapter (or llvmpipe)"),
    };
    eprintln!("viewer on {}", backend.name());
    let (src, tmp) = args.frame.open(&backend)?;
    let renderer = Renderer::new(&ctx.device, &ctx.queue, wgpu::TextureFormat::Rgba8Unorm);
    let mut app = App::new(
        src,
        tmp,
        renderer,
        args.frame.frame,
        args.script.iter().cloned().collect(),
    );
    app.load();
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([args.width as f32, args.height as f32])
            .with_title("sphere view"),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    eframe::run_native("sphere view", options, Box::new(|_cc| Ok(Box::new(app))))
        .map_err(|e| anyhow::anyhow!("the viewer window failed: {e}"))
}
