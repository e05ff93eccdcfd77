//! Embeds the default model when assets/model/small.safetensors exists (cfg
//! `embedded_model`), so the crate builds with or without it.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(embedded_model)");
    println!("cargo::rerun-if-changed=assets/model/small.safetensors");
    if std::path::Path::new("assets/model/small.safetensors").exists() {
        println!("cargo::rustc-cfg=embedded_model");
    }
}
