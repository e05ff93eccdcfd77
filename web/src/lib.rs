//! sphere in the browser: the library's WGSL engine and the viewer's renderer on the
//! page's WebGPU device, in an egui page (eframe's web runner). Static files only:
//! `tools/web/build.sh` writes web/dist/ (index.html, the wasm and its JS glue).
//!
//! `session` is the compute (model, stereo, scoring; no filesystem, no blocking),
//! `app` the page, `platform` what differs between the browser and native builds.

pub mod app;
pub mod platform;
pub mod session;

#[cfg(target_arch = "wasm32")]
mod web_main {
    use wasm_bindgen::prelude::*;
    use wasm_bindgen::JsCast;

    use crate::app::{App, PageOptions};

    /// Shows `message` in the page's error box (no WebGPU, no adapter, ...).
    fn show_error(message: &str) {
        crate::platform::publish_error(message);
        let doc = web_sys::window().and_then(|w| w.document());
        if let Some(el) = doc
            .as_ref()
            .and_then(|d| d.get_element_by_id("sphere_error"))
        {
            el.set_text_content(Some(message));
            let _ = el.set_attribute("style", "display:block");
        }
    }

    fn page_options() -> PageOptions {
        let search = web_sys::window()
            .and_then(|w| w.location().search().ok())
            .unwrap_or_default();
        let get = |key: &str| {
            search
                .trim_start_matches('?')
                .split('&')
                .find_map(|kv| kv.strip_prefix(&format!("{key}=")).map(str::to_string))
        };
        PageOptions {
            autorun: get("autorun").and_then(|v| v.parse().ok()),
            flat: get("flat").is_some_and(|v| v == "1"),
            no_stereo: get("stereo").is_some_and(|v| v == "0"),
        }
    }

    thread_local! {
        static RUNNER: eframe::WebRunner = eframe::WebRunner::new();
    }

    #[wasm_bindgen(start)]
    pub fn start() {
        wasm_bindgen_futures::spawn_local(async {
            if let Err(e) = run().await {
                show_error(&e);
            }
        });
    }

    async fn run() -> Result<(), String> {
        let window = web_sys::window().ok_or("no window")?;
        let gpu = js_sys::Reflect::get(&window.navigator(), &"gpu".into()).ok();
        if gpu.is_none_or(|g| g.is_undefined()) {
            return Err(
                "This browser has no WebGPU (navigator.gpu is missing): use a \
                        recent Chrome or Edge, or Firefox with WebGPU enabled, over https \
                        or localhost."
                    .into(),
            );
        }
        let canvas = window
            .document()
            .and_then(|d| d.get_element_by_id("sphere_canvas"))
            .ok_or("the page has no #sphere_canvas")?
            .dyn_into::<web_sys::HtmlCanvasElement>()
            .map_err(|_| "#sphere_canvas is not a canvas")?;
        let mut options = eframe::WebOptions::default();
        let mut setup = eframe::egui_wgpu::WgpuSetupCreateNew::without_display_handle();
        setup.instance_descriptor.backends = wgpu::Backends::BROWSER_WEBGPU;
        // The engine's device: the adapter's limits (128 MiB storage bindings on
        // SwiftShader) and its timestamps and subgroups.
        setup.device_descriptor = std::sync::Arc::new(|adapter: &wgpu::Adapter| {
            sphere::gpu::context::device_descriptor(adapter, &crate::app::gpu_options())
        });
        options.wgpu_options.wgpu_setup = eframe::egui_wgpu::WgpuSetup::CreateNew(setup);
        let opts = page_options();
        // The runner lives as long as the page: dropping it destroys the device.
        let runner = RUNNER.with(|r| r.clone());
        runner
            .start(
                canvas,
                options,
                Box::new(move |cc| {
                    App::new(cc, opts)
                        .map(|a| Box::new(a) as Box<dyn eframe::App>)
                        .map_err(|e| {
                            show_error(&e);
                            e.into()
                        })
                }),
            )
            .await
            .map_err(|e| format!("could not start the page on WebGPU: {e:?}"))
    }
}
