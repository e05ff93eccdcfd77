//! `sphere bench model`: the JSON report of a `tiny` run with per-kernel times
//! (`--kernels`), and the clear error the cpu backend gives for them.

mod common;

use std::process::Command;

fn sphere(args: &[&str]) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sphere"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd.output().expect("run sphere")
}

#[test]
fn bench_model_lists_the_slowest_kernels() {
    let out = sphere(&[
        "bench",
        "model",
        "--config",
        "tiny",
        "--runs",
        "1",
        "--kernels",
        "4",
        "--json",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let stages: f64 = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["seconds"].as_f64().unwrap())
        .sum();
    let kernels = v["kernels"].as_array().expect("kernels");
    println!("{kernels:#?}");
    if !common::ctx().has_timestamps() {
        // No profile runs there, so no times at all.
        assert!(kernels.is_empty());
        return;
    }
    assert_eq!(kernels.len(), 4, "tiny has more than 4 kernels");
    let secs: Vec<f64> = kernels
        .iter()
        .map(|k| k["seconds"].as_f64().unwrap())
        .collect();
    assert!(
        secs.windows(2).all(|w| w[0] >= w[1]),
        "slowest first: {secs:?}"
    );
    // The listed kernels are part of the stages' total (which holds every launch).
    assert!(
        secs.iter().sum::<f64>() <= stages * (1.0 + 1e-9),
        "{secs:?} vs {stages}"
    );
    for k in kernels {
        assert!(k["kernel"].as_str().unwrap().contains(".wgsl:"), "{k}");
        assert!(k["launches"].as_u64().unwrap() >= 1, "{k}");
    }
}

#[test]
fn per_kernel_times_on_the_cpu_backend_are_a_clear_error() {
    let out = sphere(&[
        "bench",
        "model",
        "--config",
        "tiny",
        "--backend",
        "cpu",
        "--kernels",
        "3",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--kernels times GPU launches") && err.contains("--nodes"),
        "{err}"
    );
}
