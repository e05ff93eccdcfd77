//! The WGSL sources in shaders/, embedded at build time, with `#include "file.wgsl"`
//! lines expanded, and their validation by naga with errors mapped back to the
//! original file and line.
//!
//! Storage dtypes: a line `#dtype XT 1` declares `alias XT` as the element type of the
//! tensor bound at binding 1: `f32`, or `f16` when the executor binds an f16 tensor
//! there (the f16 storage mode; the variant then starts with `enable f16;`). Kernels
//! load such tensors as `f32(x[i])` and store `XT(v)`, so they compute in f32 either way.

use std::collections::HashSet;

/// Every shader file, by name. A test checks this list against the directory.
pub const SOURCES: &[(&str, &str)] = &[
    ("common.wgsl", include_str!("../../shaders/common.wgsl")),
    (
        "trilinear.wgsl",
        include_str!("../../shaders/trilinear.wgsl"),
    ),
    ("unary.wgsl", include_str!("../../shaders/unary.wgsl")),
    ("binary.wgsl", include_str!("../../shaders/binary.wgsl")),
    ("affine.wgsl", include_str!("../../shaders/affine.wgsl")),
    ("matmul.wgsl", include_str!("../../shaders/matmul.wgsl")),
    (
        "matmul_vec4.wgsl",
        include_str!("../../shaders/matmul_vec4.wgsl"),
    ),
    ("conv.wgsl", include_str!("../../shaders/conv.wgsl")),
    (
        "conv_tiled.wgsl",
        include_str!("../../shaders/conv_tiled.wgsl"),
    ),
    (
        "pointwise.wgsl",
        include_str!("../../shaders/pointwise.wgsl"),
    ),
    (
        "maxpool2d.wgsl",
        include_str!("../../shaders/maxpool2d.wgsl"),
    ),
    ("max_axis.wgsl", include_str!("../../shaders/max_axis.wgsl")),
    (
        "upsample3d.wgsl",
        include_str!("../../shaders/upsample3d.wgsl"),
    ),
    (
        "layernorm.wgsl",
        include_str!("../../shaders/layernorm.wgsl"),
    ),
    ("softmax.wgsl", include_str!("../../shaders/softmax.wgsl")),
    ("argmax.wgsl", include_str!("../../shaders/argmax.wgsl")),
    ("gather.wgsl", include_str!("../../shaders/gather.wgsl")),
    ("cast.wgsl", include_str!("../../shaders/cast.wgsl")),
    ("image.wgsl", include_str!("../../shaders/image.wgsl")),
    ("lift.wgsl", include_str!("../../shaders/lift.wgsl")),
    ("tpv.wgsl", include_str!("../../shaders/tpv.wgsl")),
    ("topk.wgsl", include_str!("../../shaders/topk.wgsl")),
    ("gaussian.wgsl", include_str!("../../shaders/gaussian.wgsl")),
    ("head.wgsl", include_str!("../../shaders/head.wgsl")),
    ("head_bin.wgsl", include_str!("../../shaders/head_bin.wgsl")),
    (
        "head_params.wgsl",
        include_str!("../../shaders/head_params.wgsl"),
    ),
    (
        "render_mesh.wgsl",
        include_str!("../../shaders/render_mesh.wgsl"),
    ),
    (
        "stereo_common.wgsl",
        include_str!("../../shaders/stereo_common.wgsl"),
    ),
    (
        "stereo_census.wgsl",
        include_str!("../../shaders/stereo_census.wgsl"),
    ),
    (
        "stereo_cost.wgsl",
        include_str!("../../shaders/stereo_cost.wgsl"),
    ),
    (
        "stereo_aggregate.wgsl",
        include_str!("../../shaders/stereo_aggregate.wgsl"),
    ),
    (
        "stereo_wta.wgsl",
        include_str!("../../shaders/stereo_wta.wgsl"),
    ),
    (
        "stereo_lrcheck.wgsl",
        include_str!("../../shaders/stereo_lrcheck.wgsl"),
    ),
    (
        "stereo_texture.wgsl",
        include_str!("../../shaders/stereo_texture.wgsl"),
    ),
    (
        "stereo_median.wgsl",
        include_str!("../../shaders/stereo_median.wgsl"),
    ),
];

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
pub fn expand(name: &str) -> Result<Expanded, String> {
    expand_with(name, &embedded, &[])
}

/// The variant of a shader whose `#dtype` aliases of the bindings in `half` are f16.
pub fn expand_variant(name: &str, half: &[u32]) -> Result<Expanded, String> {
    expand_with(name, &embedded, half)
}

/// The bindings whose element type a shader leaves to the bound tensor (`#dtype`).
pub fn dtype_bindings(name: &str) -> Result<Vec<u32>, String> {
    Ok(expand(name)?.dtype_bindings)
}

/// `XT 1` -> ("XT", 1).
fn parse_dtype(rest: &str) -> Result<(&str, u32), String> {
    let mut words = rest.split_whitespace();
    match (
        words.next(),
        words.next().and_then(|b| b.parse().ok()),
        words.next(),
    ) {
        (Some(alias), Some(binding), None) => Ok((alias, binding)),
        _ => Err(format!(
            "#dtype wants an alias and a binding number, got {rest:?}"
        )),
    }
}

/// Like [`expand_variant`], reading files through `lookup` (tests feed broken shaders).
pub fn expand_with(name: &str, lookup: Lookup, half: &[u32]) -> Result<Expanded, String> {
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
) -> Result<(), String> {
    if !seen.insert(name.to_string()) {
        return Ok(());
    }
    let src = lookup(name).ok_or_else(|| format!("unknown shader {name:?}"))?;
    for (i, line) in src.lines().enumerate() {
        if let Some(rest) = line.trim().strip_prefix("#include") {
            let inc = rest.trim().trim_matches('"');
            expand_into(inc, lookup, half, out, seen)
                .map_err(|e| format!("shaders/{name}:{}: {e}", i + 1))?;
        } else if let Some(rest) = line.trim().strip_prefix("#dtype") {
            let (alias, binding) =
                parse_dtype(rest).map_err(|e| format!("shaders/{name}:{}: {e}", i + 1))?;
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
pub fn validate(name: &str) -> Result<naga::Module, String> {
    validate_with(name, &embedded, &[])
}

/// Validates a variant ([`expand_variant`]).
pub fn validate_variant(name: &str, half: &[u32]) -> Result<naga::Module, String> {
    validate_with(name, &embedded, half)
}

/// Like [`validate_variant`], reading files through `lookup`.
pub fn validate_with(name: &str, lookup: Lookup, half: &[u32]) -> Result<naga::Module, String> {
    let exp = expand_with(name, lookup, half)?;
    let module = naga::front::wgsl::parse_str(&exp.code).map_err(|e| {
        let line = e
            .location(&exp.code)
            .map(|l| l.line_number as usize)
            .unwrap_or(0);
        format!("{}: parse error: {}", exp.locate(line), e.message())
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
        format!(
            "{}: validation error: {}",
            exp.locate(line),
            e.emit_to_string(&exp.code)
        )
    })?;
    Ok(module)
}
