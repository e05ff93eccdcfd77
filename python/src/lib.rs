//! `sphere._sphere`: the Python binding of the sphere library (PyO3). The pure-Python
//! package `python/sphere/` re-exports it with docstrings and type stubs.
//!
//! Module map: `arrays` checks numpy arguments, `inputs` turns arrays or a dataset
//! frame into the engine's frame input, `engine` wraps the engine and its predictions,
//! `tools` holds the metrics, the stereo matcher and the pictures.

mod arrays;
mod engine;
mod inputs;
mod tools;

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use clap::ValueEnum;
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use sphere::backend::{Backend, BackendChoice};
use sphere::data::DataError;
use sphere::GpuOptions;

create_exception!(
    _sphere,
    SphereError,
    PyRuntimeError,
    "An error from the sphere engine (device, weights, dataset files); the message is the engine's."
);

/// The message of an error with its causes, as the CLI prints them.
fn chain(e: &dyn std::error::Error) -> String {
    let mut msg = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let s_msg = s.to_string();
        if !msg.contains(&s_msg) {
            msg.push_str(": ");
            msg.push_str(&s_msg);
        }
        src = s.source();
    }
    msg
}

/// Whether the error, or one of its causes, is a file that does not exist.
fn not_found(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(c) = cur {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::NotFound {
                return true;
            }
        }
        if let Some(DataError::Missing { path, .. }) = c.downcast_ref::<DataError>() {
            if !path.exists() {
                return true;
            }
        }
        cur = c.source();
    }
    false
}

/// An engine error with its message: `FileNotFoundError` when a file or directory it
/// names does not exist, else `SphereError`.
pub(crate) fn sphere_error(e: impl std::error::Error + 'static) -> PyErr {
    if not_found(&e) {
        PyFileNotFoundError::new_err(chain(&e))
    } else {
        SphereError::new_err(chain(&e))
    }
}

/// A dataset file error (as [`sphere_error`]).
pub(crate) fn data_error(e: DataError) -> PyErr {
    sphere_error(e)
}

/// Parses a string argument of a clap value enum (`backend="cpu"`), or a
/// `ValueError` that lists the choices.
pub(crate) fn choice<T: ValueEnum>(name: &str, value: &str) -> PyResult<T> {
    T::from_str(value, true).map_err(|_| {
        let known: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        PyValueError::new_err(format!(
            "{name}: {value:?} is not one of {}",
            known.join(", ")
        ))
    })
}

/// Opened backends by (choice, adapter).
type BackendCache = Mutex<HashMap<(String, Option<String>), Backend>>;

/// The process's opened backends, so that engines, the stereo matcher and the
/// renderer share a device.
fn backends() -> &'static BackendCache {
    static B: OnceLock<BackendCache> = OnceLock::new();
    B.get_or_init(Default::default)
}

/// The backend `backend` ("auto", "gpu" or "cpu") on the adapter whose name contains
/// `adapter`, opened once per process. "auto" falls back to the cpu with a Python
/// warning.
pub(crate) fn open_backend(
    py: Python<'_>,
    backend: &str,
    adapter: Option<String>,
) -> PyResult<Backend> {
    let key = (backend.to_ascii_lowercase(), adapter.clone());
    if let Some(b) = backends().lock().expect("backend cache").get(&key) {
        return Ok(b.clone());
    }
    let which: BackendChoice = choice("backend", backend)?;
    let options = GpuOptions {
        adapter,
        ..Default::default()
    };
    let (opened, warning) = py
        .detach(|| Backend::open(which, &options))
        .map_err(sphere_error)?;
    if let Some(w) = warning {
        let warnings = py.import("warnings")?;
        warnings.call_method1("warn", (w,))?;
    }
    backends()
        .lock()
        .expect("backend cache")
        .insert(key, opened.clone());
    Ok(opened)
}

#[pymodule]
fn _sphere(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("SphereError", m.py().get_type::<SphereError>())?;
    m.add("DEMO_SEQUENCE", sphere::assets::DEMO_SEQUENCE)?;
    m.add(
        "HAS_EMBEDDED_MODEL",
        sphere::assets::DEFAULT_MODEL.is_some(),
    )?;
    m.add_class::<engine::Engine>()?;
    m.add_class::<engine::Prediction>()?;
    m.add_class::<inputs::Frame>()?;
    m.add_class::<inputs::FrameLoader>()?;
    m.add_function(wrap_pyfunction!(inputs::load_frame, m)?)?;
    m.add_function(wrap_pyfunction!(tools::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(tools::stereo, m)?)?;
    m.add_function(wrap_pyfunction!(tools::render, m)?)?;
    m.add_function(wrap_pyfunction!(tools::write_demo, m)?)?;
    m.add_function(wrap_pyfunction!(tools::classes, m)?)?;
    m.add_function(wrap_pyfunction!(tools::palette, m)?)?;
    Ok(())
}
