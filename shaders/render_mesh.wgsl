// The viewer's mesh shader: instanced unit cubes and spheres, each instance placed by
// `world = center + axes * position`, lit by one directional light plus ambient (or
// flat, for pictures whose colours are checked exactly).

struct Globals {
    view_proj: mat4x4<f32>,
    light: vec4<f32>,
    // x: 1 = flat colours (no lighting)
    flags: vec4<f32>,
}

@group(0) @binding(0) var<uniform> globals: Globals;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) center: vec4<f32>,
    @location(3) axis_x: vec4<f32>,
    @location(4) axis_y: vec4<f32>,
    @location(5) axis_z: vec4<f32>,
    @location(6) normal_x: vec4<f32>,
    @location(7) normal_y: vec4<f32>,
    @location(8) normal_z: vec4<f32>,
    @location(9) color: vec4<f32>,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) color: vec4<f32>,
}

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let axes = mat3x3<f32>(v.axis_x.xyz, v.axis_y.xyz, v.axis_z.xyz);
    let nm = mat3x3<f32>(v.normal_x.xyz, v.normal_y.xyz, v.normal_z.xyz);
    let world = v.center.xyz + axes * v.position;
    var out: VertexOut;
    out.clip = globals.view_proj * vec4<f32>(world, 1.0);
    out.normal = nm * v.normal;
    out.color = v.color;
    return out;
}

@fragment
fn fs_main(f: VertexOut) -> @location(0) vec4<f32> {
    if (globals.flags.x > 0.5) {
        return f.color;
    }
    let n = normalize(f.normal);
    let lambert = max(dot(n, normalize(globals.light.xyz)), 0.0);
    let shade = 0.45 + 0.55 * lambert;
    return vec4<f32>(f.color.rgb * shade, f.color.a);
}
