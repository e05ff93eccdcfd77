//! The WGSL sources in shaders/, embedded at build time, with `#include "file.wgsl"`
//! lines expanded, and their validation by naga with errors mapped back to the
//! original file and line.
//!
//! Storage dtypes: a line `#dtype XT 1` declares `alias XT` as the element type of the
//! tensor bound at binding 1: `f32`, or `f16` when the executor binds an f16 tensor
//! there (the f16 storage mode; the variant then starts with `enable f16;`). Kernels
//! load such tensors as `f32(x[i])` and store `XT(v)`, so they compute in f32 either way.

use std::collections::HashSet;

use thiserror::Error;

/// A shader that cannot be expanded or does not validate; the messages name the file
/// and line.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ShaderError {
    #[error("unknown shader {0:?}")]
    Unknown(String),
    /// An error inside a file included at `shaders/{file}:{line}`.
    #[error("shaders/{file}:{line}: {source}")]
    Include {
        file: String,
        line: usize,
        source: Box<ShaderError>,
    },
    #[error("shaders/{file}:{line}: #dtype wants an alias and a binding number, got {text:?}")]
    Dtype {
        file: String,
        line: usize,
        text: String,
    },
    #[error("{location}: parse error: {message}")]
    Parse { location: String, message: String },
    #[error("{location}: validation error: {message}")]
    Validation { location: String, message: String },
}

/// Every shader file in shaders/, by name (listed by build.rs).
pub const SOURCES: &[(&str, &str)] = include!(concat!(env!("OUT_DIR"), "/shader_sources.rs"));

/// A shader with its includes expanded, and where each of its lines came from.
pub struct Expanded {
    pub code: String,
    /// (file, 1-based line) of every line of `code`.
    pub origin: Vec<(String, usize)>,
    /// The bindings of its `#dtype` lines, in order.
    pub dtype_bindings: Vec<u32>,
}

impl Expanded {
    /// "file:line" of a 1-based line of the expanded code.
    pub fn locate(&self, line: usize) -> String {
        match self.origin.get(line.wrapping_sub(1)) {
            Some((f, l)) => format!("shaders/{f}:{l}"),
            None => format!("(expanded line {line})"),
        }
    }
}

/// Looks a shader up by file name.
pub fn source(name: &str) -> Option<&'static str> {
    SOURCES.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// Looks up a shader's text by file name.
pub type Lookup<'a> = &'a dyn Fn(&str) -> Option<String>;

fn embedded(name: &str) -> Option<String> {
    source(name).map(str::to_string)
}

/// Expands `#include "x.wgsl"` lines (each file included at most once), every
/// `#dtype` alias f32.
pub fn expand(name: &str) -> Result<Expanded, ShaderError> {
    expand_with(name, &embedded, &[])
}

/// The variant of a shader whose `#dtype` aliases of the bindings in `half` are f16.
pub fn expand_variant(name: &str, half: &[u32]) -> Result<Expanded, ShaderError> {
    expand_with(name, &embedded, half)
}

/// The bindings whose element type a shader leaves to the bound tensor (`#dtype`).
pub fn dtype_bindings(name: &str) -> Result<Vec<u32>, ShaderError> {
    Ok(expand(name)?.dtype_bindings)
}

/// `XT 1` -> ("XT", 1).
fn parse_dtype(rest: &str) -> Option<(&str, u32)> {
    let mut words = rest.split_whitespace();
    match (
        words.next(),
        words.next().and_then(|b| b.parse().ok()),
        words.next(),
    ) {
        (Some(alias), Some(binding), None) => Some((alias, binding)),
        _ => None,
    }
}

/// Like [`expand_variant`], reading files through `lookup` (tests feed broken shaders).
pub fn expand_with(name: &str, lookup: Lookup, half: &[u32]) -> Result<Expanded, ShaderError> {
    let mut out = Expanded {
        code: String::new(),
        origin: Vec::new(),
        dtype_bindings: Vec::new(),
    };
    if !half.is_empty() {
        out.code.push_str("enable f16;\n");
        out.origin.push((name.to_string(), 0));
    }
    let mut seen = HashSet::new();
    expand_into(name, lookup, half, &mut out, &mut seen)?;
    Ok(out)
}

fn expand_into(
    name: &str,
    lookup: Lookup,
    half: &[u32],
    out: &mut Expanded,
    seen: &mut HashSet<String>,
) -> Result<(), ShaderError> {
    if !seen.insert(name.to_string()) {
        return Ok(());
    }
    let src = lookup(name).ok_or_else(|| ShaderError::Unknown(name.to_string()))?;
    for (i, line) in src.lines().enumerate() {
        if let Some(rest) = line.trim().strip_prefix("#include") {
            let inc = rest.trim().trim_matches('"');
            expand_into(inc, lookup, half, out, seen).map_err(|e| ShaderError::Include {
                file: name.to_string(),
                line: i + 1,
                source: Box::new(e),
            })?;
        } else if let Some(rest) = line.trim().strip_prefix("#dtype") {
            let (alias, binding) = parse_dtype(rest).ok_or_else(|| ShaderError::Dtype {
                file: name.to_string(),
                line: i + 1,
                text: rest.to_string(),
            })?;
            let ty = if half.contains(&binding) {
                "f16"
            } else {
                "f32"
            };
            out.code.push_str(&format!("alias {alias} = {ty};\n"));
            out.origin.push((name.to_string(), i + 1));
            out.dtype_bindings.push(binding);
        } else {
            out.code.push_str(line);
            out.code.push('\n');
            out.origin.push((name.to_string(), i + 1));
        }
    }
    Ok(())
}

/// Parses and validates a shader with naga; the error names the file and line.
pub fn validate(name: &str) -> Result<naga::Module, ShaderError> {
    validate_with(name, &embedded, &[])
}

/// Validates a variant ([`expand_variant`]).
pub fn validate_variant(name: &str, half: &[u32]) -> Result<naga::Module, ShaderError> {
    validate_with(name, &embedded, half)
}

/// Like [`validate_variant`], reading files through `lookup`.
pub fn validate_with(
    name: &str,
    lookup: Lookup,
    half: &[u32],
) -> Result<naga::Module, ShaderError> {
    let exp = expand_with(name, lookup, half)?;
    let module = naga::front::wgsl::parse_str(&exp.code).map_err(|e| {
        let line = e
            .location(&exp.code)
            .map(|l| l.line_number as usize)
            .unwrap_or(0);
        ShaderError::Parse {
            location: exp.locate(line),
            message: e.message().to_string(),
        }
    })?;
    let mut validator = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    );
    validator.validate(&module).map_err(|e| {
        let line = e
            .spans()
            .next()
            .map(|(span, _)| span.location(&exp.code).line_number as usize)
            .unwrap_or(0);
        ShaderError::Validation {
            location: exp.locate(line),
            message: e.emit_to_string(&exp.code),
        }
    })?;
    Ok(module)
}
