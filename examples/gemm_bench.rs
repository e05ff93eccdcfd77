//! Shapes of the GEMM microkernel on this adapter: `C[oc, t] = Σ_ic W[oc, ic] V[ic, t]`
//! at 128 x 128 channels over 16,384 columns, each thread a block of A output channels
//! x T vec4 columns, the weights from a 64 KiB uniform array (broadcast from lanes or
//! read at a subgroup-uniform index) and V from a storage buffer (or computed, to see
//! what the loads cost). `cargo run --release --example gemm_bench` (rounds alternate
//! the variants; compare within one run).
use std::time::Instant;

use sphere::{GpuContext, GpuOptions};

const IC: u32 = 128;
const OC: u32 = 128;
const COLS: u32 = 4096; // vec4 columns

/// One variant: `a` output channels x `t` vec4 columns a thread; `bcast`: the weights
/// loaded by lanes and shared by subgroupBroadcast (A = 16 only), else uniform loads at
/// a subgroup-uniform index; `load`: V from storage, else computed in place.
struct Variant {
    name: &'static str,
    a: u32,
    t: u32,
    bcast: bool,
    load: bool,
    /// Where V comes from: "storage", "none" (computed), "texture", "uniform", "workgroup".
    src: &'static str,
}

fn shader(v: &Variant) -> String {
    let (a, t) = (v.a, v.t);
    let mut s = String::new();
    s += "@group(0) @binding(0) var<storage, read> v: array<vec4<f32>>;\n";
    s += "@group(0) @binding(1) var<uniform> w: array<vec4<f32>, 4096>;\n";
    s += "@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;\n";
    if v.src == "texture" {
        s += "@group(0) @binding(3) var tex: texture_2d<f32>;\n";
    }
    if v.src == "texarray" {
        s += "@group(0) @binding(5) var texa: texture_2d_array<f32>;\n";
    }
    if v.src == "uniform" {
        s += "@group(0) @binding(4) var<uniform> vu: array<vec4<f32>, 4096>;\n";
    }
    if v.src == "workgroup" {
        s += "var<workgroup> sh: array<vec4<f32>, 32>;\n";
    }
    s += "@compute @workgroup_size(64)\n";
    s += "fn main(@builtin(global_invocation_id) g: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32, @builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {\n";
    let col_threads = COLS / t;
    if v.src == "workgroup" {
        // A workgroup: the 8 channel blocks (one a subgroup) x 8 columns.
        s += "    let col = wid.x * 8u + lid % 8u;\n";
        s += "    let ob = lid / 8u;\n";
    } else {
        s += &format!("    let col = (g.x % {col_threads}u) * {t}u;\n");
        s += &format!("    let ob = g.x / {col_threads}u;\n");
    }
    s += "    if (ob * ";
    s += &format!("{a}u >= {OC}u) {{ return; }}\n");
    for i in 0..a * t {
        s += &format!("    var a{i} = vec4<f32>(0.0);\n");
    }
    s += &format!("    for (var ci = 0u; ci < {IC}u; ci += 4u) {{\n");
    if v.src == "workgroup" {
        s += &format!("        if (lid < 32u) {{ sh[lid] = v[(ci + lid / 8u) * {COLS}u + wid.x * 8u + lid % 8u]; }}\n");
        s += "        workgroupBarrier();\n";
    }
    for k in 0..4 {
        // V columns of channel ci + k.
        for j in 0..t {
            if v.src == "texture" {
                s += &format!("        let x{k}_{j} = textureLoad(tex, vec2<u32>(col + {j}u, ci + {k}u), 0);\n");
            } else if v.src == "texarray" {
                s += &format!("        let x{k}_{j} = textureLoad(texa, vec2<u32>(col + {j}u, (ci + {k}u) % 32u), (ci + {k}u) / 32u, 0);\n");
            } else if v.src == "uniform" {
                s += &format!(
                    "        let x{k}_{j} = vu[((ci + {k}u) * 32u + col + {j}u) & 4095u];\n"
                );
            } else if v.src == "workgroup" {
                s += &format!("        let x{k}_{j} = sh[{k}u * 8u + lid % 8u];\n");
            } else if v.load {
                s += &format!("        let x{k}_{j} = v[(ci + {k}u) * {COLS}u + col + {j}u];\n");
            } else {
                s += &format!("        let x{k}_{j} = vec4<f32>(f32(ci + {k}u + col + {j}u));\n");
            }
        }
        // Weights W[oc, ci + k] for the block's channels: stored [ic][oc] as vec4s.
        if v.bcast {
            s += &format!(
                "        let wl{k} = w[((ci + {k}u) * {OC}u + ob * 16u + (lane & 7u)) / 4u][(lane & 7u) % 4u];\n"
            );
            s += &format!(
                "        let wh{k} = w[((ci + {k}u) * {OC}u + ob * 16u + 8u + (lane & 7u)) / 4u][(lane & 7u) % 4u];\n"
            );
            for o in 0..16 {
                let src = if o < 8 { "wl" } else { "wh" };
                s += &format!(
                    "        let w{k}_{o} = subgroupBroadcast({src}{k}, {}u);\n",
                    o % 8
                );
            }
        } else {
            for q in 0..a / 4 {
                s += &format!(
                    "        let wq{k}_{q} = w[((ci + {k}u) * {OC}u + ob * {a}u) / 4u + {q}u];\n"
                );
                for c in 0..4 {
                    let comp = ["x", "y", "z", "w"][c as usize];
                    s += &format!("        let w{k}_{} = wq{k}_{q}.{comp};\n", q * 4 + c);
                }
            }
        }
        for o in 0..a {
            for j in 0..t {
                s += &format!("        a{} += w{k}_{o} * x{k}_{j};\n", o * t + j);
            }
        }
    }
    if v.src == "workgroup" {
        s += "        workgroupBarrier();\n";
    }
    s += "    }\n";
    for o in 0..a {
        for j in 0..t {
            s += &format!(
                "    out[(ob * {a}u + {o}u) * {COLS}u + col + {j}u] = a{};\n",
                o * t + j
            );
        }
    }
    s += "}\n";
    s
}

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
    let variants = [
        Variant {
            name: "16x1 bcast",
            a: 16,
            t: 1,
            bcast: true,
            load: true,
            src: "storage",
        },
        Variant {
            name: "16x1 bcast noload",
            a: 16,
            t: 1,
            bcast: true,
            load: false,
            src: "none",
        },
        Variant {
            name: "16x1 bcast texture",
            a: 16,
            t: 1,
            bcast: true,
            load: false,
            src: "texture",
        },
        Variant {
            name: "16x1 bcast texarray",
            a: 16,
            t: 1,
            bcast: true,
            load: false,
            src: "texarray",
        },
        Variant {
            name: "16x1 bcast uniform",
            a: 16,
            t: 1,
            bcast: true,
            load: false,
            src: "uniform",
        },
        Variant {
            name: "16x1 bcast workgroup",
            a: 16,
            t: 1,
            bcast: true,
            load: true,
            src: "workgroup",
        },
        Variant {
            name: "16x1 uniform",
            a: 16,
            t: 1,
            bcast: false,
            load: true,
            src: "storage",
        },
        Variant {
            name: "8x1 uniform",
            a: 8,
            t: 1,
            bcast: false,
            load: true,
            src: "storage",
        },
        Variant {
            name: "4x1 uniform",
            a: 4,
            t: 1,
            bcast: false,
            load: true,
            src: "storage",
        },
        Variant {
            name: "4x2 uniform",
            a: 4,
            t: 2,
            bcast: false,
            load: true,
            src: "storage",
        },
        Variant {
            name: "8x2 uniform",
            a: 8,
            t: 2,
            bcast: false,
            load: true,
            src: "storage",
        },
        Variant {
            name: "4x4 uniform",
            a: 4,
            t: 4,
            bcast: false,
            load: true,
            src: "storage",
        },
    ];
    let n = (IC * COLS) as usize;
    let data: Vec<f32> = (0..n * 4).map(|i| (i % 97) as f32 * 0.01).collect();
    let buf = |size: u64, usage| {
        d.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size,
            usage,
            mapped_at_creation: false,
        })
    };
    use wgpu::BufferUsages as U;
    let v = buf((n * 16) as u64, U::STORAGE | U::COPY_DST);
    ctx.queue.write_buffer(&v, 0, bytemuck::cast_slice(&data));
    let ub = buf(65536, U::UNIFORM | U::COPY_DST);
    ctx.queue
        .write_buffer(&ub, 0, bytemuck::cast_slice(&data[..16384]));
    let out = buf((OC * COLS * 16) as u64, U::STORAGE);
    let tex = d.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: COLS,
            height: IC,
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
            bytes_per_row: Some(COLS * 16),
            rows_per_image: Some(IC),
        },
        wgpu::Extent3d {
            width: COLS,
            height: IC,
            depth_or_array_layers: 1,
        },
    );
    let view = tex.create_view(&Default::default());
    let texa = d.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: COLS,
            height: 32,
            depth_or_array_layers: IC / 32,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::STORAGE_BINDING,
        view_formats: &[],
    });
    let viewa = texa.create_view(&wgpu::TextureViewDescriptor {
        dimension: Some(wgpu::TextureViewDimension::D2Array),
        ..Default::default()
    });
    stores(ctx, &v, &texa);
    let kernels: Vec<_> = variants
        .iter()
        .map(|var| {
            let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: None,
                source: wgpu::ShaderSource::Wgsl(shader(var).into()),
            });
            let p = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: None,
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 1,
                resource: ub.as_entire_binding(),
            }];
            entries.push(wgpu::BindGroupEntry {
                binding: 2,
                resource: out.as_entire_binding(),
            });
            if var.src == "texture" {
                entries.push(wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wgpu::BindingResource::TextureView(&view),
                });
            }
            if var.src == "texarray" {
                entries.push(wgpu::BindGroupEntry {
                    binding: 5,
                    resource: wgpu::BindingResource::TextureView(&viewa),
                });
            }
            if var.src == "uniform" {
                entries.push(wgpu::BindGroupEntry {
                    binding: 4,
                    resource: ub.as_entire_binding(),
                });
            }
            if var.load {
                entries.push(wgpu::BindGroupEntry {
                    binding: 0,
                    resource: v.as_entire_binding(),
                });
            }
            let bg = d.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &p.get_bind_group_layout(0),
                entries: &entries,
            });
            let threads = (OC / var.a) * (COLS / var.t);
            (var, p, bg, threads.div_ceil(64))
        })
        .collect();
    let reps = 10;
    let flop = 2.0 * (IC * OC) as f64 * (COLS * 4) as f64 * reps as f64;
    for round in 0..4 {
        for (var, p, bg, groups) in &kernels {
            let t = Instant::now();
            let mut enc = d.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(p);
                pass.set_bind_group(0, bg, &[]);
                for _ in 0..reps {
                    pass.dispatch_workgroups(*groups, 1, 1);
                }
            }
            ctx.queue.submit([enc.finish()]);
            d.poll(wgpu::PollType::wait_indefinitely()).unwrap();
            let s = t.elapsed().as_secs_f64();
            if round > 0 {
                println!(
                    "round {round} {:>20}: {:7.1} ms, {:.1} GFLOP/s",
                    var.name,
                    s * 1e3,
                    flop / s / 1e9
                );
            }
        }
    }
}

/// What a vec4 store costs a thread: to a storage buffer, or to a storage texture.
fn stores(ctx: &GpuContext, buf: &wgpu::Buffer, tex: &wgpu::Texture) {
    let d = &ctx.device;
    let src = format!(
        "@group(0) @binding(0) var<storage, read_write> b: array<vec4<f32>>;
@group(0) @binding(1) var t: texture_storage_2d_array<rgba32float, write>;
@compute @workgroup_size(64)
fn to_buffer(@builtin(global_invocation_id) g: vec3<u32>) {{
    for (var i = 0u; i < {IC}u; i++) {{ b[i * {COLS}u + g.x] = vec4<f32>(f32(i + g.x)); }}
}}
@compute @workgroup_size(64)
fn to_texture(@builtin(global_invocation_id) g: vec3<u32>) {{
    for (var i = 0u; i < {IC}u; i++) {{
        textureStore(t, vec2<u32>(g.x, i % 32u), i / 32u, vec4<f32>(f32(i + g.x)));
    }}
}}
"
    );
    let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: None,
        source: wgpu::ShaderSource::Wgsl(src.into()),
    });
    let view = tex.create_view(&wgpu::TextureViewDescriptor {
        dimension: Some(wgpu::TextureViewDimension::D2Array),
        ..Default::default()
    });
    for round in 0..3 {
        for entry in ["to_buffer", "to_texture"] {
            let p = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: None,
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
            let entries = if entry == "to_buffer" {
                vec![wgpu::BindGroupEntry {
                    binding: 0,
                    resource: buf.as_entire_binding(),
                }]
            } else {
                vec![wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&view),
                }]
            };
            let bg = d.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &p.get_bind_group_layout(0),
                entries: &entries,
            });
            let t = std::time::Instant::now();
            let mut enc = d.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&p);
                pass.set_bind_group(0, &bg, &[]);
                for _ in 0..10 {
                    pass.dispatch_workgroups(COLS / 64, 1, 1);
                }
            }
            ctx.queue.submit([enc.finish()]);
            d.poll(wgpu::PollType::wait_indefinitely()).unwrap();
            let s = t.elapsed().as_secs_f64();
            if round > 0 {
                let ns = s * 1e9 / (10.0 * (IC * COLS) as f64);
                println!(
                    "round {round} store {entry:>10}: {:.1} ms, {ns:.2} ns a vec4 store a thread",
                    s * 1e3
                );
            }
        }
    }
}
