//! The 3D viewport's wgpu renderer: the scene cloud P^w (or one frame's back-projected calibrated
//! depth D^m_t) as screen-space point splats, the bodies' meshes M(Φ^w, θ, β, Γ^w) per track, the
//! camera trajectory G_t with frusta and the current frame's image on its near plane, a floor grid
//! and axes — all in the reconstruction's world frame (paper §3.3, Fig. 1). It draws into its own
//! colour + depth targets (egui's render pass has no depth buffer), which the app shows as an egui
//! texture and the benchmark and screenshots read back; nothing here knows egui.
//!
//! Shaders live in `shaders/` (one WGSL file per pipeline, with `common.wgsl` prepended). GPU
//! structs are `#[repr(C)]` + bytemuck with their sizes checked at compile time.

mod buffers;
pub mod camera;
mod geometry;
mod pipelines;
mod raster;
mod vertices;

use eframe::wgpu;
use glam::{Mat4, Vec3};

use buffers::Stream;
pub use camera::OrbitCamera;
pub use geometry::{grid_lines, shuffle_points, vertex_normals};
use pipelines::Pipelines;
use raster::Raster;
pub use vertices::*;

/// The format of the colour target (sRGB: shaders work in linear light).
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// What a view needs besides the geometry.
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub view_from_world: Mat4,
    pub clip_from_view: Mat4,
    pub point_size_px: f32,
    pub point_color: PointColor,
    pub up: Vec3,
    pub floor_height: f32,
    pub depth_ramp_m: [f32; 2],
    pub height_ramp_m: f32,
    pub background: [f32; 3],
    /// Draw at most this many points (0: all). Clouds are uploaded in a shuffled order, so the
    /// first N are a uniform sample: the viewer draws a budget while the camera moves.
    pub point_budget: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("no GPU adapter: {0}")]
    Adapter(String),
    #[error("cannot open the GPU device: {0}")]
    Device(String),
    #[error("reading the rendered image back failed: {0}")]
    Readback(String),
}

struct Targets {
    size: [u32; 2],
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
}

/// The renderer: pipelines, the scene's buffers and the targets it draws into.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    globals: wgpu::Buffer,
    globals_group: wgpu::BindGroup,
    pipes: Pipelines,
    raster: Option<Raster>,
    /// Points by the compute rasteriser (when the device has one) rather than instanced quads.
    compute_points: bool,
    sampler: wgpu::Sampler,
    points: Stream,
    mesh_vertices: Stream,
    mesh_indices: Stream,
    lines: Stream,
    image_quad: Stream,
    image_group: Option<(wgpu::BindGroup, [u32; 2], wgpu::Texture)>,
    targets: Option<Targets>,
    adapter: String,
}

impl Renderer {
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue) -> Self {
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let globals_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT | wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let globals_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("globals"),
            layout: &globals_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let pipes = Pipelines::new(device, &globals_layout);
        let raster = Raster::new(device, &globals_layout);
        // Storage only where the compute path reads it (WebGL-class devices refuse the usage).
        let point_usage = if raster.is_some() {
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::STORAGE
        } else {
            wgpu::BufferUsages::VERTEX
        };
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("frame"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        Self {
            device: device.clone(),
            queue: queue.clone(),
            globals,
            globals_group,
            pipes,
            compute_points: raster.is_some(),
            raster,
            sampler,
            points: Stream::new("points", point_usage),
            mesh_vertices: Stream::new("mesh vertices", wgpu::BufferUsages::VERTEX),
            mesh_indices: Stream::new("mesh indices", wgpu::BufferUsages::INDEX),
            lines: Stream::new("lines", wgpu::BufferUsages::VERTEX),
            image_quad: Stream::new("image quad", wgpu::BufferUsages::VERTEX),
            image_group: None,
            targets: None,
            adapter: String::new(),
        }
    }

    /// A renderer on its own device, without a window (benchmarks, screenshots, tests); prefers a
    /// real GPU and falls back to a software one (lavapipe).
    pub fn headless() -> Result<Self, RenderError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| RenderError::Adapter(e.to_string()))?;
        // The GL backend only works with the adapter's own limits.
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("synchmr"),
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device(e.to_string()))?;
        let mut r = Self::new(&device, &queue);
        let i = adapter.get_info();
        r.adapter = format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type);
        Ok(r)
    }

    /// The adapter of a [`Renderer::headless`] one (for benchmark reports).
    pub fn adapter_info(&self) -> &str {
        &self.adapter
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// How the points are drawn: "compute" (the default where the device can) or "quads".
    pub fn point_raster(&self) -> &'static str {
        if self.compute_points {
            "compute"
        } else {
            "quads"
        }
    }

    /// Draws the points with the compute rasteriser when `on` and the device has one, else as
    /// instanced quads (benchmarks compare the two).
    pub fn set_compute_points(&mut self, on: bool) {
        self.compute_points = on && self.raster.is_some();
    }

    pub fn set_points(&mut self, points: &[PointVertex]) {
        self.points.upload(&self.device, &self.queue, points);
    }

    pub fn set_meshes(&mut self, vertices: &[MeshVertex], indices: &[u32]) {
        self.mesh_vertices
            .upload(&self.device, &self.queue, vertices);
        self.mesh_indices.upload(&self.device, &self.queue, indices);
    }

    pub fn set_lines(&mut self, lines: &[LineVertex]) {
        self.lines.upload(&self.device, &self.queue, lines);
    }

    /// The frame's image (RGBA8, sRGB) on the quad `corners` (top-left, top-right, bottom-right,
    /// bottom-left), or none.
    pub fn set_image(&mut self, image: Option<(&[u8], [u32; 2], [Vec3; 4])>) {
        let Some((rgba, size, c)) = image else {
            self.image_quad.count = 0;
            return;
        };
        if rgba.len() != (size[0] * size[1] * 4) as usize || size[0] == 0 || size[1] == 0 {
            self.image_quad.count = 0;
            return;
        }
        if self.image_group.as_ref().is_none_or(|(_, s, _)| *s != size) {
            let texture = self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some("frame image"),
                size: wgpu::Extent3d {
                    width: size[0],
                    height: size[1],
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: COLOR_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            let view = texture.create_view(&Default::default());
            let group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("frame image"),
                layout: &self.pipes.image_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::Sampler(&self.sampler),
                    },
                ],
            });
            self.image_group = Some((group, size, texture));
        }
        if let Some((_, _, texture)) = &self.image_group {
            self.queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                rgba,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(size[0] * 4),
                    rows_per_image: Some(size[1]),
                },
                wgpu::Extent3d {
                    width: size[0],
                    height: size[1],
                    depth_or_array_layers: 1,
                },
            );
        }
        let v = |p: Vec3, uv: [f32; 2]| ImageVertex {
            position: p.to_array(),
            uv,
        };
        let quad = [
            v(c[0], [0.0, 0.0]),
            v(c[1], [1.0, 0.0]),
            v(c[2], [1.0, 1.0]),
            v(c[0], [0.0, 0.0]),
            v(c[2], [1.0, 1.0]),
            v(c[3], [0.0, 1.0]),
        ];
        self.image_quad.upload(&self.device, &self.queue, &quad);
    }

    pub fn point_count(&self) -> u32 {
        self.points.count
    }

    fn ensure_targets(&mut self, size: [u32; 2]) {
        if self.targets.as_ref().is_some_and(|t| t.size == size) {
            return;
        }
        let extent = wgpu::Extent3d {
            width: size[0],
            height: size[1],
            depth_or_array_layers: 1,
        };
        let color = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewport colour"),
            size: extent,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: COLOR_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewport depth"),
            size: extent,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let color_view = color.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        self.targets = Some(Targets {
            size,
            color,
            color_view,
            depth_view,
        });
    }

    /// Draws everything into the colour target of `size` pixels and submits; returns the
    /// target's view (re-created when the size changes).
    pub fn render(&mut self, size: [u32; 2], view: &View) -> &wgpu::TextureView {
        let size = [size[0].max(1), size[1].max(1)];
        self.ensure_targets(size);
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals(size, view)));
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("viewport"),
            });
        let n_points = if view.point_budget > 0 {
            view.point_budget.min(self.points.count)
        } else {
            self.points.count
        };
        let rasterised = match (&mut self.raster, self.points.live()) {
            // A target too large for one storage binding falls back to the quads.
            (Some(raster), Some(points)) if self.compute_points && raster.fits(size) => {
                Some(raster.rasterise(
                    &self.device,
                    &mut encoder,
                    &self.globals_group,
                    points,
                    u64::from(n_points),
                    size,
                ))
            }
            _ => None,
        };
        if let Some(t) = &self.targets {
            self.draw(
                &mut encoder,
                t,
                view.background,
                rasterised.as_ref(),
                n_points,
            );
        }
        self.queue.submit([encoder.finish()]);
        match &self.targets {
            Some(t) => &t.color_view,
            None => unreachable!("ensure_targets just made them"),
        }
    }

    /// The render pass: meshes, then the points (the compute raster's resolve when it ran, else
    /// instanced quads of the first `n_points`), the frame's image, and the lines.
    fn draw(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        t: &Targets,
        background: [f32; 3],
        rasterised: Option<&wgpu::BindGroup>,
        n_points: u32,
    ) {
        let [r, g, b] = background.map(f64::from);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("viewport"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &t.color_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a: 1.0 }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &t.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.globals_group, &[]);
        if let (Some(vb), Some(ib)) = (self.mesh_vertices.live(), self.mesh_indices.live()) {
            pass.set_pipeline(&self.pipes.mesh);
            pass.set_vertex_buffer(0, vb.slice(..));
            pass.set_index_buffer(ib.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..self.mesh_indices.count, 0, 0..1);
        }
        match (rasterised, &self.raster, self.points.live()) {
            (Some(group), Some(raster), _) => {
                pass.set_pipeline(&raster.resolve);
                pass.set_bind_group(1, group, &[]);
                pass.draw(0..3, 0..1);
            }
            (None, _, Some(b)) => {
                pass.set_pipeline(&self.pipes.points);
                pass.set_vertex_buffer(0, b.slice(..));
                pass.draw(0..6, 0..n_points);
            }
            _ => {}
        }
        if let (Some(b), Some((group, _, _))) = (self.image_quad.live(), &self.image_group) {
            pass.set_pipeline(&self.pipes.image);
            pass.set_bind_group(1, group, &[]);
            pass.set_vertex_buffer(0, b.slice(..));
            pass.draw(0..self.image_quad.count, 0..1);
        }
        if let Some(b) = self.lines.live() {
            pass.set_pipeline(&self.pipes.lines);
            pass.set_vertex_buffer(0, b.slice(..));
            pass.draw(0..self.lines.count, 0..1);
        }
    }

    /// Blocks until the GPU has finished what was submitted (benchmarks time whole frames).
    pub fn wait(&self) -> Result<(), RenderError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| RenderError::Readback(e.to_string()))
    }

    /// The last rendered image, RGBA8 (sRGB), row-major.
    pub fn read_back(&self) -> Result<image::RgbaImage, RenderError> {
        let Some(t) = &self.targets else {
            return Err(RenderError::Readback("nothing rendered yet".into()));
        };
        let [w, h] = t.size;
        // Rows of a texture copy are aligned to 256 bytes.
        let row = (w * 4).div_ceil(256) * 256;
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: u64::from(row * h),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &t.color,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        rx.recv()
            .map_err(|e| RenderError::Readback(e.to_string()))?
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let data = buffer
            .slice(..)
            .get_mapped_range()
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let mut pixels = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h as usize {
            let start = y * row as usize;
            pixels.extend_from_slice(&data[start..start + (w * 4) as usize]);
        }
        drop(data);
        buffer.unmap();
        image::RgbaImage::from_raw(w, h, pixels)
            .ok_or_else(|| RenderError::Readback("image size".into()))
    }
}

/// The view's uniforms for a target of `size` pixels.
fn globals(size: [u32; 2], view: &View) -> Globals {
    Globals {
        clip_from_world: (view.clip_from_view * view.view_from_world).to_cols_array_2d(),
        view_from_world: view.view_from_world.to_cols_array_2d(),
        viewport: [
            size[0] as f32,
            size[1] as f32,
            view.point_size_px,
            view.point_color.code(),
        ],
        up: [view.up.x, view.up.y, view.up.z, view.floor_height],
        ramp: [
            view.depth_ramp_m[0],
            view.depth_ramp_m[1],
            view.height_ramp_m,
            0.0,
        ],
    }
}
