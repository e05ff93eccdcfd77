//! Every WGSL file in shaders/ is embedded and passes naga's parser and validator;
//! a broken shader is reported with its file and line.

use sphere::gpu::shaders::{
    dtype_bindings, expand_variant, validate, validate_variant, validate_with, SOURCES,
};

#[test]
fn every_shader_file_is_embedded_and_valid() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    on_disk.sort();
    let mut embedded: Vec<String> = SOURCES.iter().map(|(n, _)| n.to_string()).collect();
    embedded.sort();
    assert_eq!(
        on_disk, embedded,
        "shaders/ and gpu::shaders::SOURCES differ"
    );
    for (name, _) in SOURCES {
        if let Err(e) = validate(name) {
            panic!("{e}");
        }
        println!("{name}: valid");
    }
}

/// The f16 storage variants: every shader with `#dtype` bindings also validates with
/// all of them f16 (and with each alone), and the variant enables f16.
#[test]
fn f16_storage_variants_are_valid() {
    let mut generic = 0;
    for (name, _) in SOURCES {
        let bindings = dtype_bindings(name).unwrap();
        if bindings.is_empty() {
            continue;
        }
        generic += 1;
        let code = expand_variant(name, &bindings).unwrap().code;
        assert!(code.starts_with("enable f16;"), "{name}");
        assert!(code.contains("= f16;"), "{name}");
        if let Err(e) = validate_variant(name, &bindings) {
            panic!("{name} with {bindings:?} f16: {e}");
        }
        for b in &bindings {
            if let Err(e) = validate_variant(name, &[*b]) {
                panic!("{name} with binding {b} f16: {e}");
            }
        }
        println!("{name}: f16 bindings {bindings:?} valid");
    }
    assert!(generic >= 10, "only {generic} shaders take f16 tensors");
    assert_eq!(
        dtype_bindings("conv_tiled.wgsl").unwrap(),
        vec![1, 4, 5, 6, 8, 9]
    );
}

#[test]
fn a_broken_shader_names_its_file_and_line() {
    let lookup = |name: &str| -> Option<String> {
        match name {
            "broken.wgsl" => Some(
                "#include \"common.wgsl\"\n// a comment\nfn f() -> f32 { return 1.0 + ; }\n".into(),
            ),
            "bad_type.wgsl" => Some("\n\nfn g() -> u32 { let x: f32 = 1.0; return x; }\n".into()),
            other => sphere::gpu::shaders::SOURCES
                .iter()
                .find(|(n, _)| *n == other)
                .map(|(_, s)| s.to_string()),
        }
    };
    let err = validate_with("broken.wgsl", &lookup, &[])
        .unwrap_err()
        .to_string();
    println!("{err}");
    assert!(err.contains("shaders/broken.wgsl:3"), "{err}");
    assert!(err.contains("parse error"), "{err}");
    let err = validate_with("bad_type.wgsl", &lookup, &[])
        .unwrap_err()
        .to_string();
    println!("{err}");
    assert!(err.contains("shaders/bad_type.wgsl:3"), "{err}");
    assert!(err.contains("validation error"), "{err}");
}
