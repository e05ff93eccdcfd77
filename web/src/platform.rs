//! What differs between the browser and a native build of the page's code: running a
//! future, the clock, downloads, and the results the page hands to scripts (the
//! headless test reads `window.sphereResult`).

use std::future::Future;

use crate::session::{Completed, SessionError};

#[cfg(target_arch = "wasm32")]
mod imp {
    use super::*;
    use wasm_bindgen::{JsCast, JsValue};

    pub fn spawn(f: impl Future<Output = ()> + 'static) {
        wasm_bindgen_futures::spawn_local(f);
    }

    /// The names and bytes of dropped files.
    pub async fn read_dropped(
        files: &[eframe::egui::DroppedFileHandle],
    ) -> Result<Vec<(String, Vec<u8>)>, SessionError> {
        let mut out = Vec::new();
        for f in files {
            let name = f.path().display().to_string();
            let bytes = f
                .bytes_async()
                .await
                .map_err(|e| SessionError::Other(format!("{name}: {e}")))?;
            out.push((name, bytes));
        }
        Ok(out)
    }

    pub fn now_seconds() -> f64 {
        web_sys::window()
            .and_then(|w| w.performance())
            .map_or(0.0, |p| p.now() / 1000.0)
    }

    /// Saves `bytes` as a browser download named `name`.
    pub fn download(name: &str, bytes: &[u8]) {
        let result = (|| -> Result<(), JsValue> {
            let array = js_sys::Uint8Array::from(bytes);
            let parts = js_sys::Array::of1(&array);
            let opts = web_sys::BlobPropertyBag::new();
            opts.set_type("application/octet-stream");
            let blob = web_sys::Blob::new_with_u8_array_sequence_and_options(&parts, &opts)?;
            let url = web_sys::Url::create_object_url_with_blob(&blob)?;
            let doc = web_sys::window()
                .and_then(|w| w.document())
                .ok_or("no document")?;
            let a: web_sys::HtmlAnchorElement = doc.create_element("a")?.dyn_into()?;
            a.set_href(&url);
            a.set_download(name);
            a.click();
            web_sys::Url::revoke_object_url(&url)?;
            Ok(())
        })();
        if let Err(e) = result {
            web_sys::console::error_2(&"download failed".into(), &e);
        }
    }

    fn set(target: &JsValue, key: &str, value: &JsValue) {
        let _ = js_sys::Reflect::set(target, &key.into(), value);
    }

    /// `window.sphereResult`: the labels file, scores, times and the adapter.
    pub fn publish(done: &Completed, seconds: f64) {
        let Some(window) = web_sys::window() else {
            return;
        };
        let r = js_sys::Object::new();
        set(&r, "name", &done.name.as_str().into());
        set(&r, "depth", &done.depth.into());
        set(&r, "seconds", &seconds.into());
        set(
            &r,
            "labels",
            &js_sys::Uint8Array::from(done.label_file.as_slice()).into(),
        );
        if let Some(rep) = &done.report {
            set(&r, "miou", &rep.miou.into());
            set(&r, "scIou", &rep.sc_iou.into());
            set(&r, "report", &rep.to_json().into());
        }
        let stages = js_sys::Object::new();
        for (name, s) in &done.stages {
            set(&stages, name, &(*s).into());
        }
        set(&r, "stages", &stages.into());
        set(&window, "sphereResult", &r.into());
        web_sys::console::log_1(
            &format!(
                "sphere: {} in {seconds:.2} s{}",
                done.name,
                done.report
                    .as_ref()
                    .map_or(String::new(), |r| format!(", mIoU {:.2}", 100.0 * r.miou))
            )
            .into(),
        );
    }

    /// `window.sphereError`: why the page could not run.
    pub fn publish_error(message: &str) {
        if let Some(window) = web_sys::window() {
            set(&window, "sphereError", &message.into());
        }
        web_sys::console::error_1(&message.into());
    }
}

#[cfg(not(target_arch = "wasm32"))]
mod imp {
    use super::*;

    pub fn spawn(f: impl Future<Output = ()> + 'static) {
        pollster::block_on(f);
    }

    pub async fn read_dropped(
        files: &[eframe::egui::DroppedFileHandle],
    ) -> Result<Vec<(String, Vec<u8>)>, SessionError> {
        files
            .iter()
            .map(|f| {
                let name = f.path().display().to_string();
                f.bytes()
                    .map(|b| (name.clone(), b))
                    .map_err(|e| SessionError::Other(format!("{name}: {e}")))
            })
            .collect()
    }

    pub fn now_seconds() -> f64 {
        use std::time::{SystemTime, UNIX_EPOCH};
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    }

    pub fn download(name: &str, bytes: &[u8]) {
        let _ = std::fs::write(name, bytes);
    }

    pub fn publish(_done: &Completed, _seconds: f64) {}

    pub fn publish_error(message: &str) {
        eprintln!("{message}");
    }
}

pub use imp::*;
