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

/// The `while` loops that were reviewed to end, by file and their exact line: none has
/// naga's loop bound (gpu::pipelines::runtime_checks).
const REVIEWED_WHILES: &[(&str, &str)] = &[(
    // Insertion sort: j only falls, and the loop stops at 0.
    "stereo_median.wgsl",
    "while (j > 0u && v[j - 1u] > e) { v[j] = v[j - 1u]; j--; }",
)];

/// Text without `//` comments.
fn code_lines(src: &str) -> Vec<&str> {
    src.lines()
        .map(|l| l.split("//").next().unwrap_or("").trim())
        .collect()
}

/// The counter of a `for (...)` header (the text between its parentheses), or why the
/// loop might not end: it must be `var n = init; n < bound; n++` or
/// `n += <constant>u`.
fn counted_loop(header: &str) -> Result<String, String> {
    let parts: Vec<&str> = header.split(';').map(str::trim).collect();
    let [init, cond, step] = parts[..] else {
        return Err("not three clauses".into());
    };
    let name = init
        .strip_prefix("var ")
        .and_then(|r| r.split('=').next())
        .map(|n| {
            n.trim()
                .trim_end_matches(|c: char| c == ':' || c.is_whitespace())
        })
        .filter(|n| !n.is_empty() && n.chars().all(|c| c.is_alphanumeric() || c == '_'))
        .ok_or("the first clause declares no counter")?
        .to_string();
    if !cond.starts_with(&format!("{name} < ")) {
        return Err(format!("the condition is not `{name} < bound`"));
    }
    let stepped = step == format!("{name}++")
        || step
            .strip_prefix(&format!("{name} += "))
            .and_then(|c| c.strip_suffix('u'))
            .is_some_and(|c| c.parse::<u32>().is_ok_and(|c| c > 0));
    if !stepped {
        return Err(format!(
            "the step is not `{name}++` or `{name} += <constant>u`"
        ));
    }
    Ok(name)
}

/// Whether `line` assigns to `name` (=, op=, ++ or --) other than by declaring it.
fn assigns(line: &str, name: &str) -> bool {
    let bytes = line.as_bytes();
    let word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut from = 0;
    while let Some(at) = line[from..].find(name) {
        let start = from + at;
        let end = start + name.len();
        from = end;
        if (start > 0 && (word(bytes[start - 1]) || bytes[start - 1] == b'.'))
            || (end < bytes.len() && word(bytes[end]))
        {
            continue;
        }
        let before = line[..start].trim_end();
        if before.ends_with("var") || before.ends_with("let") {
            continue;
        }
        let after = line[end..].trim_start();
        let op = [
            "++", "--", "+=", "-=", "*=", "/=", "%=", "&=", "|=", "^=", ">>=", "<<=",
        ];
        if op.iter().any(|o| after.starts_with(o))
            || (after.starts_with('=') && !after.starts_with("=="))
        {
            return true;
        }
    }
    false
}

/// naga's loop bound is off for our kernels (gpu::pipelines::runtime_checks), so every
/// loop must end by its form: a `for` over a counter stepped up by a constant to a
/// bound and assigned nowhere in its body, or a reviewed `while`; no `loop`.
#[test]
fn every_shader_loop_ends() {
    let mut problems = Vec::new();
    let mut fors = 0;
    for (file, src) in SOURCES {
        let lines = code_lines(src);
        let mut counters = Vec::new();
        for (i, line) in lines.iter().enumerate() {
            let at = |what: &str| format!("shaders/{file}:{}: {what}: {line}", i + 1);
            if line
                .split(|c: char| !c.is_alphanumeric() && c != '_')
                .any(|w| w == "loop")
            {
                problems.push(at("a `loop`"));
            }
            if line.contains("while (") && !REVIEWED_WHILES.contains(&(file, line)) {
                problems.push(at("an unreviewed `while`"));
            }
            let mut rest = *line;
            while let Some(p) = rest.find("for (") {
                let header = &rest[p + 5..];
                let Some(close) = header.find(") {").or_else(|| header.rfind(')')) else {
                    problems.push(at("a `for` header that does not close on its line"));
                    break;
                };
                match counted_loop(&header[..close]) {
                    Ok(name) => counters.push((i, name)),
                    Err(why) => problems.push(at(&why)),
                }
                fors += 1;
                rest = &header[close..];
            }
        }
        // The loop's lines, from its header to the brace that closes its body.
        for (h, name) in &counters {
            let mut depth = 0i32;
            for (i, line) in lines.iter().enumerate().skip(*h) {
                let code = if i == *h {
                    // The header's own step clause assigns the counter.
                    line.split_once(") {").map_or("", |(_, body)| body)
                } else {
                    line
                };
                if assigns(code, name) {
                    problems.push(format!(
                        "shaders/{file}:{}: assigns loop counter `{name}` (loop at line {}): {line}",
                        i + 1,
                        h + 1
                    ));
                }
                depth += line.matches('{').count() as i32 - line.matches('}').count() as i32;
                if depth <= 0 {
                    break;
                }
            }
        }
    }
    assert!(
        fors > 100,
        "only {fors} `for` loops found: the scan is broken"
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_loop_scan_catches_loops_that_may_not_end() {
    assert_eq!(counted_loop("var i = 0u; i < n; i++"), Ok("i".to_string()));
    assert_eq!(
        counted_loop("var c = 0u; c < CH; c += 4u"),
        Ok("c".to_string())
    );
    assert!(counted_loop("var i = n; i > 0u; i--").is_err());
    assert!(counted_loop("var i = 0u; i <= n; i++").is_err());
    assert!(counted_loop("var i = 0u; i < n; i += step").is_err());
    assert!(counted_loop("var i = 0u; i < n; i += 0u").is_err());
    assert!(counted_loop("; i < n; i++").is_err());
    assert!(assigns("i = i + 1u;", "i"));
    assert!(assigns("x[0] = 1.0; i--;", "i"));
    assert!(!assigns("let i = 3u;", "i"));
    assert!(!assigns("if (i == 3u) { ii = 2u; a.i = 1u; }", "i"));
}
