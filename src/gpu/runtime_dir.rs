//! `XDG_RUNTIME_DIR` for Mesa's software Vulkan driver: without it, lavapipe's window
//! system code prints "error: XDG_RUNTIME_DIR is invalid or not set" for every device
//! created, though compute works. A headless run has no session to give it one, so the
//! binary makes a private directory, quietly.
use std::path::PathBuf;

/// Sets `XDG_RUNTIME_DIR` to a private directory (`TMP/sphere-runtime-UID`, mode 0700)
/// when it is unset or not a directory. Call it at the start of `main`, before any
/// thread exists: it changes the process environment.
pub fn ensure_runtime_dir() {
    let current = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from);
    if current.as_ref().is_some_and(|p| p.is_dir()) {
        return;
    }
    if let Some(dir) = private_dir() {
        std::env::set_var("XDG_RUNTIME_DIR", dir);
    }
}

#[cfg(not(unix))]
fn private_dir() -> Option<PathBuf> {
    None
}

#[cfg(unix)]
fn private_dir() -> Option<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let uid = std::fs::metadata("/proc/self").map(|m| m.uid()).ok()?;
    let dir = std::env::temp_dir().join(format!("sphere-runtime-{uid}"));
    if !dir.is_dir() {
        std::fs::DirBuilder::new().mode(0o700).create(&dir).ok()?;
    }
    // Someone else's directory (or a world-readable one) is not private: leave it.
    let meta = std::fs::metadata(&dir).ok()?;
    (meta.uid() == uid && meta.permissions().mode() & 0o077 == 0).then_some(dir)
}
