//! `sphere info` on the default adapter and on the cpu backend.

use std::process::Command;

fn sphere(args: &[&str]) -> (bool, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sphere"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    let out = cmd.output().expect("run sphere");
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn info_prints_adapter_features_limits_and_passes_the_self_check() {
    let (ok, text) = sphere(&["info"]);
    println!("{text}");
    assert!(ok, "{text}");
    for needle in [
        "adapter ",
        "backend ",
        "features ",
        "max_storage_buffer_binding_size",
        "self-check passed",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in:\n{text}");
    }
}

#[test]
fn info_on_the_cpu_backend() {
    let (ok, text) = sphere(&["info", "--backend", "cpu"]);
    println!("{text}");
    assert!(ok, "{text}");
    assert!(text.contains("using: cpu"), "{text}");
    assert!(text.contains("self-check passed"), "{text}");
}

#[test]
fn an_unknown_adapter_is_a_clear_error() {
    let (ok, text) = sphere(&["info", "--adapter", "no-such-gpu-xyz"]);
    assert!(!ok);
    assert!(
        text.contains("no adapter matches \"no-such-gpu-xyz\"")
            && text.contains("available adapters"),
        "{text}"
    );
}
