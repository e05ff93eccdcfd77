//! What one vec4 load costs a thread on this adapter, by where it comes from: a storage
//! buffer, a texture, a uniform array, workgroup memory, or nothing (the loop alone).
//! On llvmpipe a storage load is a loop over the SIMD lanes (README, Measured), which
//! this makes visible. `cargo run --release --example load_bench` (rounds alternate the
//! kinds; the host is noisy, compare within one run). `TINY=1`: 5000 dispatches of one
//! workgroup each instead, which measures the cost of a dispatch.
use std::time::Instant;

use sphere::{GpuContext, GpuOptions};

const SRC: &str = r#"
// Every kernel names every binding (the `acc.x < -1e30` lines never run), so that one
// bind group layout, made by the pipelines' automatic layouts, fits them all.
@group(0) @binding(0) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(1) var tex: texture_2d<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(3) var<uniform> u: array<vec4<f32>, 4096>;
var<workgroup> sh: array<vec4<f32>, 64>;

const W: u32 = 1024u;
const K: u32 = 256u;

// K vec4 loads a thread from a storage buffer (coalesced rows of W).
@compute @workgroup_size(64)
fn from_storage(@builtin(global_invocation_id) g: vec3<u32>) {
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < K; i++) { acc += v[i * W + g.x]; }
    if (acc.x < -1e30) { acc += u[0] + textureLoad(tex, vec2<u32>(0u, 0u), 0); }
    out[g.x] = acc;
}

// The same from an rgba32float texture (textureLoad).
@compute @workgroup_size(64)
fn from_texture(@builtin(global_invocation_id) g: vec3<u32>) {
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < K; i++) { acc += textureLoad(tex, vec2<u32>(g.x, i), 0); }
    if (acc.x < -1e30) { acc += v[0] + u[0]; }
    out[g.x] = acc;
}

// From a 64 KiB uniform array, a different element per lane.
@compute @workgroup_size(64)
fn from_uniform(@builtin(global_invocation_id) g: vec3<u32>) {
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < K; i++) { acc += u[(i * 64u + g.x) & 4095u]; }
    if (acc.x < -1e30) { acc += v[0] + textureLoad(tex, vec2<u32>(0u, 0u), 0); }
    out[g.x] = acc;
}

// From workgroup memory (filled by one storage load a thread).
@compute @workgroup_size(64)
fn from_workgroup(@builtin(global_invocation_id) g: vec3<u32>,
             @builtin(local_invocation_index) li: u32) {
    sh[li] = v[g.x];
    workgroupBarrier();
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < K; i++) { acc += sh[(i + li) & 63u]; }
    if (acc.x < -1e30) { acc += u[0] + textureLoad(tex, vec2<u32>(0u, 0u), 0); }
    out[g.x] = acc;
}

// The loop alone, no load.
@compute @workgroup_size(64)
fn loop_only(@builtin(global_invocation_id) g: vec3<u32>) {
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < K; i++) { acc += vec4<f32>(f32(i * 64u + g.x)); }
    if (acc.x < -1e30) { acc += u[0] + v[0] + textureLoad(tex, vec2<u32>(0u, 0u), 0); }
    out[g.x] = acc;
}
"#;

fn main() {
    let ctx = GpuContext::new(&GpuOptions::default()).expect("adapter");
    ctx.scoped(|| {
        run(&ctx);
        Ok(())
    })
    .expect("device error");
}

fn run(ctx: &GpuContext) {
    let d = &ctx.device;
    let (w, k) = (1024u32, 256u32);
    let n = (w * k) as usize; // vec4s
    let data: Vec<f32> = (0..n * 4).map(|i| (i % 97) as f32).collect();
    let v = d.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: (n * 16) as u64,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.queue.write_buffer(&v, 0, bytemuck::cast_slice(&data));
    let tex = d.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: w,
            height: k,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    ctx.queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture: &tex,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        bytemuck::cast_slice(&data),
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(w * 16),
            rows_per_image: Some(k),
        },
        wgpu::Extent3d {
            width: w,
            height: k,
            depth_or_array_layers: 1,
        },
    );
    let out = d.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: (w * 16) as u64,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: None,
        source: wgpu::ShaderSource::Wgsl(SRC.into()),
    });
    let view = tex.create_view(&Default::default());
    let ub = d.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: 65536,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.queue
        .write_buffer(&ub, 0, bytemuck::cast_slice(&data[..16384]));
    let tiny = std::env::var_os("TINY").is_some();
    let kinds = [
        "from_storage",
        "from_texture",
        "from_uniform",
        "from_workgroup",
        "loop_only",
    ];
    let kernels: Vec<_> = kinds
        .iter()
        .map(|&entry| {
            let p = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: None,
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
            let bg = d.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &p.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: v.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: out.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: ub.as_entire_binding(),
                    },
                ],
            });
            (entry, p, bg)
        })
        .collect();
    let reps: u32 = if tiny { 5000 } else { 200 };
    let groups = if tiny { 1 } else { w / 64 };
    let loads = reps as f64 * groups as f64 * 64.0 * k as f64;
    // Round 0 warms up (its first dispatches compile the shaders); it is not reported.
    for round in 0..4 {
        for (entry, p, bg) in &kernels {
            let t = Instant::now();
            let mut enc = d.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(p);
                pass.set_bind_group(0, bg, &[]);
                for _ in 0..reps {
                    pass.dispatch_workgroups(groups, 1, 1);
                }
            }
            ctx.queue.submit([enc.finish()]);
            d.poll(wgpu::PollType::wait_indefinitely()).unwrap();
            let s = t.elapsed().as_secs_f64();
            if round > 0 {
                let ms = s * 1e3;
                let ns = s * 1e9 / loads;
                println!(
                    "round {round} {entry:>14}: {ms:7.1} ms for {reps} dispatches, \
                     {ns:.2} ns a load a thread"
                );
            }
        }
    }
}
