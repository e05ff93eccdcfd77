//! The 3D renderer of the viewer and of `sphere render`: instanced cubes (voxels,
//! anchors, frustum edges) with a depth buffer, then alpha-blended spheres (Gaussians)
//! back to front. It draws into any colour target of the device (the window's
//! texture in `sphere view`) or offscreen into an image.

use glam::{Mat4, Vec3};
use wgpu::util::DeviceExt;

use super::camera::OrbitCamera;
use super::primitives::{Instance, Layers};
use crate::data::image::RgbImage;
use crate::gpu::shaders;

/// Lighting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Shading {
    /// One directional light and ambient.
    #[default]
    Lit,
    /// The instances' colours as they are (for pictures whose colours are counted).
    Flat,
}

pub const BACKGROUND: [u8; 3] = [24, 26, 32];
const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    light: [f32; 4],
    flags: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
}

/// A unit cube (-1..1) as 36 vertices with face normals.
fn cube_mesh() -> Vec<Vertex> {
    let mut v = Vec::with_capacity(36);
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let mut n = [0.0; 3];
            n[axis] = sign;
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let corner = |s: f32, t: f32| {
                let mut p = [0.0; 3];
                p[axis] = sign;
                p[a] = s;
                p[b] = t;
                p
            };
            let quad = [
                corner(-1.0, -1.0),
                corner(1.0, -1.0),
                corner(1.0, 1.0),
                corner(-1.0, 1.0),
            ];
            for i in [0, 1, 2, 0, 2, 3] {
                v.push(Vertex {
                    position: quad[i],
                    normal: n,
                });
            }
        }
    }
    v
}

/// A unit sphere (latitude-longitude, 12 x 24) as triangles with smooth normals.
fn sphere_mesh() -> Vec<Vertex> {
    let (rings, segs) = (12, 24);
    let at = |r: usize, s: usize| {
        let th = std::f32::consts::PI * r as f32 / rings as f32;
        let ph = 2.0 * std::f32::consts::PI * s as f32 / segs as f32;
        let p = [th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()];
        Vertex {
            position: p,
            normal: p,
        }
    };
    let mut v = Vec::new();
    for r in 0..rings {
        for s in 0..segs {
            let (a, b, c, d) = (at(r, s), at(r + 1, s), at(r + 1, s + 1), at(r, s + 1));
            v.extend([a, b, c, a, c, d]);
        }
    }
    v
}

/// The pipelines and meshes; one per device and colour format.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    opaque: wgpu::RenderPipeline,
    blended: wgpu::RenderPipeline,
    cube: (wgpu::Buffer, u32),
    sphere: (wgpu::Buffer, u32),
    globals: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    pub format: wgpu::TextureFormat,
    pub shading: Shading,
}

impl Renderer {
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, format: wgpu::TextureFormat) -> Self {
        let code = shaders::expand("render_mesh.wgsl")
            .expect("embedded shader")
            .code;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render_mesh.wgsl"),
            source: wgpu::ShaderSource::Wgsl(code.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewer globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("viewer"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let vertex_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        let instance_attrs = wgpu::vertex_attr_array![
            2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
            6 => Float32x4, 7 => Float32x4, 8 => Float32x4, 9 => Float32x4
        ];
        let pipeline = |blend: bool| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(if blend {
                    "viewer blended"
                } else {
                    "viewer opaque"
                }),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[
                        Some(wgpu::VertexBufferLayout {
                            array_stride: std::mem::size_of::<Vertex>() as u64,
                            step_mode: wgpu::VertexStepMode::Vertex,
                            attributes: &vertex_attrs,
                        }),
                        Some(wgpu::VertexBufferLayout {
                            array_stride: std::mem::size_of::<Instance>() as u64,
                            step_mode: wgpu::VertexStepMode::Instance,
                            attributes: &instance_attrs,
                        }),
                    ],
                },
                primitive: wgpu::PrimitiveState {
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH,
                    depth_write_enabled: Some(!blend),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: blend.then_some(wgpu::BlendState::ALPHA_BLENDING),
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let opaque = pipeline(false);
        let blended = pipeline(true);
        let mesh = |label: &str, v: Vec<Vertex>| {
            let n = v.len() as u32;
            let b = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(&v),
                usage: wgpu::BufferUsages::VERTEX,
            });
            (b, n)
        };
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("viewer globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("viewer globals"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        Self {
            device: device.clone(),
            queue: queue.clone(),
            opaque,
            blended,
            cube: mesh("cube", cube_mesh()),
            sphere: mesh("sphere", sphere_mesh()),
            globals,
            bind_group,
            format,
            shading: Shading::Lit,
        }
    }

    /// Records the picture into `target` (colour, `format`) of `size` pixels.
    pub fn draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        size: (u32, u32),
        camera: &OrbitCamera,
        layers: &Layers,
    ) {
        let depth = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer depth"),
            size: wgpu::Extent3d {
                width: size.0,
                height: size.1,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let depth_view = depth.create_view(&Default::default());
        let vp: Mat4 = camera.view_proj(size.0 as f32 / size.1.max(1) as f32);
        let globals = Globals {
            view_proj: vp.to_cols_array_2d(),
            light: [0.35, 0.5, 0.8, 0.0],
            flags: [(self.shading == Shading::Flat) as u32 as f32, 0.0, 0.0, 0.0],
        };
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));
        // Translucent spheres back to front, for blending.
        let eye = camera.eye();
        let mut spheres = layers.spheres.clone();
        spheres.sort_by(|a, b| {
            let d = |i: &Instance| (Vec3::from_array(i.center) - eye).length_squared();
            d(b).total_cmp(&d(a))
        });
        let instances = |label: &str, v: &[Instance]| {
            (!v.is_empty()).then(|| {
                self.device
                    .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                        label: Some(label),
                        contents: bytemuck::cast_slice(v),
                        usage: wgpu::BufferUsages::VERTEX,
                    })
            })
        };
        let cubes = instances("cube instances", &layers.cubes);
        let balls = instances("sphere instances", &spheres);
        let bg = BACKGROUND.map(|c| srgb_to_linear(c, self.format));
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("viewer"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: bg[0],
                        g: bg[1],
                        b: bg[2],
                        a: 1.0,
                    }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.bind_group, &[]);
        if let Some(b) = &cubes {
            pass.set_pipeline(&self.opaque);
            pass.set_vertex_buffer(0, self.cube.0.slice(..));
            pass.set_vertex_buffer(1, b.slice(..));
            pass.draw(0..self.cube.1, 0..layers.cubes.len() as u32);
        }
        if let Some(b) = &balls {
            pass.set_pipeline(&self.blended);
            pass.set_vertex_buffer(0, self.sphere.0.slice(..));
            pass.set_vertex_buffer(1, b.slice(..));
            pass.draw(0..self.sphere.1, 0..spheres.len() as u32);
        }
    }

    /// Renders offscreen and reads the picture back.
    pub fn render_image(
        &self,
        camera: &OrbitCamera,
        layers: &Layers,
        width: u32,
        height: u32,
    ) -> RgbImage {
        let texture = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer offscreen"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: self.format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("render"),
            });
        self.draw(&mut encoder, &view, (width, height), camera, layers);
        let row = (width * 4).div_ceil(256) * 256;
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("viewer readback"),
            size: (row * height) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([encoder.finish()]);
        let slice = readback.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        let mapped = slice.get_mapped_range().expect("mapped readback");
        let mut data = Vec::with_capacity((width * height * 3) as usize);
        let bgra = matches!(
            self.format,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        );
        for y in 0..height as usize {
            let line = &mapped[y * row as usize..y * row as usize + width as usize * 4];
            for px in line.chunks_exact(4) {
                if bgra {
                    data.extend([px[2], px[1], px[0]]);
                } else {
                    data.extend([px[0], px[1], px[2]]);
                }
            }
        }
        drop(mapped);
        readback.unmap();
        RgbImage {
            width,
            height,
            data,
        }
    }
}

/// A clear colour for `format`: sRGB targets take linear values.
fn srgb_to_linear(c: u8, format: wgpu::TextureFormat) -> f64 {
    let v = c as f64 / 255.0;
    if format.is_srgb() {
        if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        }
    } else {
        v
    }
}
