//! Embeds the default model when assets/model/small.safetensors exists (cfg
//! `embedded_model`), so the crate builds with or without it; and lists every
//! shaders/*.wgsl file for `gpu::shaders::SOURCES`, so a new kernel needs no
//! registration.
use std::path::Path;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(embedded_model)");
    println!("cargo::rerun-if-changed=assets/model/small.safetensors");
    if Path::new("assets/model/small.safetensors").exists() {
        println!("cargo::rustc-cfg=embedded_model");
    }
    shader_sources();
}

/// Writes `$OUT_DIR/shader_sources.rs`: `&[(file name, include_str!(path)), ...]`.
fn shader_sources() {
    println!("cargo::rerun-if-changed=shaders");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("shaders/")
        .map(|e| {
            e.expect("shaders/ entry")
                .file_name()
                .into_string()
                .expect("UTF-8 name")
        })
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    names.sort();
    let mut code = String::from("&[\n");
    for n in &names {
        let path = dir.join(n);
        code.push_str(&format!(
            "    ({n:?}, include_str!({:?})),\n",
            path.display().to_string()
        ));
    }
    code.push_str("]\n");
    let out = Path::new(&std::env::var("OUT_DIR").expect("OUT_DIR")).join("shader_sources.rs");
    std::fs::write(out, code).expect("write shader_sources.rs");
}
