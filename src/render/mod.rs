//! The 3D viewport's wgpu renderer: the scene cloud P^w (or one frame's back-projected calibrated
//! depth D^m_t) as screen-space point splats, the bodies' meshes M(Φ^w, θ, β, Γ^w) per track, the
//! camera trajectory G_t with frusta and the current frame's image on its near plane, a floor grid
//! and axes — all in the reconstruction's world frame (paper §3.3, Fig. 1). It draws into its own
//! colour + depth targets (egui's render pass has no depth buffer), which the app shows as an egui
//! texture and the benchmark and screenshots read back; nothing here knows egui.
//!
//! Shaders live in `shaders/` (one WGSL file per pipeline, with `common.wgsl` prepended). GPU
//! structs are `#[repr(C)]` + bytemuck with their sizes checked at compile time.

pub mod camera;

use std::borrow::Cow;

use bytemuck::{Pod, Zeroable};
use eframe::wgpu;
use eframe::wgpu::util::DeviceExt;
use glam::{Mat4, Vec3};

pub use camera::OrbitCamera;

/// The format of the colour target (sRGB: shaders work in linear light).
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Per-view uniforms; `common.wgsl`'s `Globals`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Globals {
    pub clip_from_world: [[f32; 4]; 4],
    pub view_from_world: [[f32; 4]; 4],
    /// Target width, height (px), splat diameter (px), colour mode.
    pub viewport: [f32; 4],
    /// The world's up, and the floor's height along it.
    pub up: [f32; 4],
    /// Depth ramp near, far (m); height ramp span (m); unused.
    pub ramp: [f32; 4],
}
const _: () = assert!(std::mem::size_of::<Globals>() == 176);

/// One point of the cloud: position and sRGB colour with the human flag in the top byte.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct PointVertex {
    pub position: [f32; 3],
    pub color: u32,
}
const _: () = assert!(std::mem::size_of::<PointVertex>() == 16);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct MeshVertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub color: u32,
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<MeshVertex>() == 32);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct LineVertex {
    pub position: [f32; 3],
    pub color: u32,
}
const _: () = assert!(std::mem::size_of::<LineVertex>() == 16);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ImageVertex {
    pub position: [f32; 3],
    pub uv: [f32; 2],
}
const _: () = assert!(std::mem::size_of::<ImageVertex>() == 20);

/// Packs an sRGB colour and a flag into a vertex colour.
pub fn pack_color(rgb: [u8; 3], flag: u8) -> u32 {
    u32::from_le_bytes([rgb[0], rgb[1], rgb[2], flag])
}

/// A cloud point's colour: sRGB, the human flag (bit 7 of the top byte) and a confidence in
/// [0, 1] (bits 0–6), as `point_colour` in `shaders/common.wgsl` reads them.
pub fn pack_point_color(rgb: [u8; 3], human: bool, confidence: f32) -> u32 {
    let c = (confidence.clamp(0.0, 1.0) * 127.0).round() as u8;
    pack_color(rgb, if human { 0x80 | c } else { c })
}

/// The human flag of a colour made by [`pack_point_color`].
pub fn point_is_human(color: u32) -> bool {
    color >> 31 == 1
}

/// The confidence (0–1, in steps of 1/127) of a colour made by [`pack_point_color`].
pub fn point_confidence(color: u32) -> f32 {
    ((color >> 24) & 0x7f) as f32 / 127.0
}

/// How the cloud's points are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PointColor {
    #[default]
    Rgb,
    /// Distance along the viewing axis.
    Depth,
    /// Height above the floor along the world's up.
    Height,
    /// Points the scene stage marked as on a person.
    Human,
    /// The scene stage's confidence in the point (how many keyframes agree on its depth).
    Confidence,
}

impl PointColor {
    pub const ALL: [PointColor; 5] = [
        PointColor::Rgb,
        PointColor::Depth,
        PointColor::Height,
        PointColor::Human,
        PointColor::Confidence,
    ];

    pub fn label(self) -> &'static str {
        match self {
            PointColor::Rgb => "RGB",
            PointColor::Depth => "depth",
            PointColor::Height => "height",
            PointColor::Human => "human flag",
            PointColor::Confidence => "confidence",
        }
    }

    fn code(self) -> f32 {
        match self {
            PointColor::Rgb => 0.0,
            PointColor::Depth => 1.0,
            PointColor::Height => 2.0,
            PointColor::Human => 3.0,
            PointColor::Confidence => 4.0,
        }
    }
}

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

/// A buffer that grows to fit and remembers how many elements it holds.
struct Stream {
    buffer: Option<wgpu::Buffer>,
    capacity: u64,
    count: u32,
    usage: wgpu::BufferUsages,
    label: &'static str,
}

impl Stream {
    fn new(label: &'static str, usage: wgpu::BufferUsages) -> Self {
        Self {
            buffer: None,
            capacity: 0,
            count: 0,
            usage: usage | wgpu::BufferUsages::COPY_DST,
            label,
        }
    }

    fn upload<T: Pod>(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, data: &[T]) {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        self.count = data.len() as u32;
        if bytes.is_empty() {
            return;
        }
        match &self.buffer {
            Some(b) if self.capacity >= bytes.len() as u64 => queue.write_buffer(b, 0, bytes),
            _ => {
                self.buffer = Some(
                    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                        label: Some(self.label),
                        contents: bytes,
                        usage: self.usage,
                    }),
                );
                self.capacity = bytes.len() as u64;
            }
        }
    }

    fn live(&self) -> Option<&wgpu::Buffer> {
        self.buffer.as_ref().filter(|_| self.count > 0)
    }
}

/// The compute point rasteriser (`shaders/points_raster.wgsl`, `points_resolve.wgsl`) and the
/// per-pixel buffer it draws into.
struct Raster {
    depth: wgpu::ComputePipeline,
    colour: wgpu::ComputePipeline,
    resolve: wgpu::RenderPipeline,
    points_layout: wgpu::BindGroupLayout,
    resolve_layout: wgpu::BindGroupLayout,
    /// Depth keys then colours, 2 × width × height u32, and the size it is for.
    buffer: Option<(wgpu::Buffer, [u32; 2])>,
    /// The most points one bind group may hold (the storage binding limit, aligned).
    chunk: u64,
    max_groups: u32,
    /// The largest storage binding: the per-pixel buffer must fit in one.
    max_binding: u64,
}

const RASTER_WORKGROUP: u32 = 256;

fn storage_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    read_only: bool,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl Raster {
    /// The compute path where the device has compute shaders with storage buffers, else none (the
    /// instanced quads draw the points).
    fn new(device: &wgpu::Device, globals_layout: &wgpu::BindGroupLayout) -> Option<Self> {
        let limits = device.limits();
        if limits.max_compute_workgroup_size_x < RASTER_WORKGROUP
            || limits.max_compute_invocations_per_workgroup < RASTER_WORKGROUP
            || limits.max_storage_buffers_per_shader_stage < 2
            || limits.max_compute_workgroups_per_dimension == 0
        {
            return None;
        }
        let points_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raster points"),
            entries: &[
                storage_entry(0, wgpu::ShaderStages::COMPUTE, true),
                storage_entry(1, wgpu::ShaderStages::COMPUTE, false),
            ],
        });
        let resolve_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raster resolve"),
            entries: &[storage_entry(0, wgpu::ShaderStages::FRAGMENT, true)],
        });
        let compute_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("raster"),
            bind_group_layouts: &[Some(globals_layout), Some(&points_layout)],
            immediate_size: 0,
        });
        let resolve_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("raster resolve"),
                bind_group_layouts: &[Some(globals_layout), Some(&resolve_layout)],
                immediate_size: 0,
            });
        let module = shader(
            device,
            "points raster",
            include_str!("../../shaders/points_raster.wgsl"),
        );
        let compute = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&compute_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let resolve_module = shader(
            device,
            "points resolve",
            include_str!("../../shaders/points_resolve.wgsl"),
        );
        let resolve = pipeline(
            device,
            PipelineSpec {
                name: "points resolve",
                module: &resolve_module,
                layout: &resolve_pipeline_layout,
                buffers: &[],
                topology: wgpu::PrimitiveTopology::TriangleList,
                blend: None,
            },
        );
        let align = u64::from(limits.min_storage_buffer_offset_alignment.max(16));
        let bytes = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let chunk = (bytes / align * align / std::mem::size_of::<PointVertex>() as u64).max(1);
        Some(Self {
            depth: compute("depth"),
            colour: compute("colour"),
            resolve,
            points_layout,
            resolve_layout,
            buffer: None,
            chunk,
            max_groups: limits.max_compute_workgroups_per_dimension,
            max_binding: bytes,
        })
    }

    /// Whether a target of `size` pixels fits the per-pixel buffer (a key and a colour per pixel).
    fn fits(&self, size: [u32; 2]) -> bool {
        8 * u64::from(size[0]) * u64::from(size[1]) <= self.max_binding
    }

    fn ensure_buffer(&mut self, device: &wgpu::Device, size: [u32; 2]) -> &wgpu::Buffer {
        if self.buffer.as_ref().is_none_or(|(_, s)| *s != size) {
            let bytes = 2 * u64::from(size[0]) * u64::from(size[1]) * 4;
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("point raster"),
                size: bytes,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.buffer = Some((buffer, size));
        }
        match &self.buffer {
            Some((b, _)) => b,
            None => unreachable!("made above"),
        }
    }

    /// Records the two compute passes over the first `count` points of `points`, and returns the
    /// bind group the resolve draw reads.
    fn rasterise(
        &mut self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        globals: &wgpu::BindGroup,
        points: &wgpu::Buffer,
        count: u64,
        size: [u32; 2],
    ) -> wgpu::BindGroup {
        let stride = std::mem::size_of::<PointVertex>() as u64;
        let (chunk, max_groups) = (self.chunk, self.max_groups);
        let raster = self.ensure_buffer(device, size).clone();
        // Only the depth keys need clearing: a colour is read where a key was written this frame.
        encoder.clear_buffer(
            &raster,
            0,
            Some(u64::from(size[0]) * u64::from(size[1]) * 4),
        );
        let groups: Vec<(wgpu::BindGroup, [u32; 2])> = (0..count.div_ceil(chunk))
            .map(|c| {
                let n = chunk.min(count - c * chunk);
                let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("raster points"),
                    layout: &self.points_layout,
                    entries: &[
                        wgpu::BindGroupEntry {
                            binding: 0,
                            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                                buffer: points,
                                offset: c * chunk * stride,
                                size: wgpu::BufferSize::new(n * stride),
                            }),
                        },
                        wgpu::BindGroupEntry {
                            binding: 1,
                            resource: raster.as_entire_binding(),
                        },
                    ],
                });
                let workgroups = n.div_ceil(u64::from(RASTER_WORKGROUP)).max(1) as u32;
                let x = workgroups.min(max_groups);
                (group, [x, workgroups.div_ceil(x)])
            })
            .collect();
        for pipeline in [&self.depth, &self.colour] {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("point raster"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, globals, &[]);
            for (group, [x, y]) in &groups {
                pass.set_bind_group(1, group, &[]);
                pass.dispatch_workgroups(*x, *y, 1);
            }
        }
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("raster resolve"),
            layout: &self.resolve_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: raster.as_entire_binding(),
            }],
        })
    }
}

/// The renderer: pipelines, the scene's buffers and the targets it draws into.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    globals: wgpu::Buffer,
    globals_group: wgpu::BindGroup,
    points_pipeline: wgpu::RenderPipeline,
    raster: Option<Raster>,
    /// Points by the compute rasteriser (when the device has one) rather than instanced quads.
    compute_points: bool,
    mesh_pipeline: wgpu::RenderPipeline,
    lines_pipeline: wgpu::RenderPipeline,
    image_pipeline: wgpu::RenderPipeline,
    image_layout: wgpu::BindGroupLayout,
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

fn shader(device: &wgpu::Device, name: &str, body: &str) -> wgpu::ShaderModule {
    let source = format!("{}\n{}", include_str!("../../shaders/common.wgsl"), body);
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(Cow::Owned(source)),
    })
}

struct PipelineSpec<'a> {
    name: &'a str,
    module: &'a wgpu::ShaderModule,
    layout: &'a wgpu::PipelineLayout,
    buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    topology: wgpu::PrimitiveTopology,
    blend: Option<wgpu::BlendState>,
}

fn pipeline(device: &wgpu::Device, spec: PipelineSpec<'_>) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(spec.name),
        layout: Some(spec.layout),
        vertex: wgpu::VertexState {
            module: spec.module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: spec.buffers,
        },
        primitive: wgpu::PrimitiveState {
            topology: spec.topology,
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module: spec.module,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: COLOR_FORMAT,
                blend: spec.blend,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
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
        let image_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame image"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&globals_layout)],
            immediate_size: 0,
        });
        let image_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("image"),
                bind_group_layouts: &[Some(&globals_layout), Some(&image_layout)],
                immediate_size: 0,
            });

        let points_module = shader(device, "points", include_str!("../../shaders/points.wgsl"));
        let mesh_module = shader(device, "mesh", include_str!("../../shaders/mesh.wgsl"));
        let lines_module = shader(device, "lines", include_str!("../../shaders/lines.wgsl"));
        let image_module = shader(device, "image", include_str!("../../shaders/image.wgsl"));
        let point_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Uint32];
        let mesh_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Uint32];
        let image_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x2];
        let tri = wgpu::PrimitiveTopology::TriangleList;
        let points_pipeline = pipeline(
            device,
            PipelineSpec {
                name: "points",
                module: &points_module,
                layout: &layout,
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 16,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &point_attrs,
                })],
                topology: tri,
                blend: None,
            },
        );
        let mesh_pipeline = pipeline(
            device,
            PipelineSpec {
                name: "mesh",
                module: &mesh_module,
                layout: &layout,
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 32,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &mesh_attrs,
                })],
                topology: tri,
                blend: None,
            },
        );
        let lines_pipeline = pipeline(
            device,
            PipelineSpec {
                name: "lines",
                module: &lines_module,
                layout: &layout,
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 16,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &point_attrs,
                })],
                topology: wgpu::PrimitiveTopology::LineList,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
            },
        );
        let image_pipeline = pipeline(
            device,
            PipelineSpec {
                name: "image",
                module: &image_module,
                layout: &image_pipeline_layout,
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 20,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &image_attrs,
                })],
                topology: tri,
                blend: None,
            },
        );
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
            points_pipeline,
            compute_points: raster.is_some(),
            raster,
            mesh_pipeline,
            lines_pipeline,
            image_pipeline,
            image_layout,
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
                layout: &self.image_layout,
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
        let g = Globals {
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
        };
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&g));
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
            let [r, gr, b] = view.background.map(f64::from);
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("viewport"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &t.color_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r,
                            g: gr,
                            b,
                            a: 1.0,
                        }),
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
                pass.set_pipeline(&self.mesh_pipeline);
                pass.set_vertex_buffer(0, vb.slice(..));
                pass.set_index_buffer(ib.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..self.mesh_indices.count, 0, 0..1);
            }
            match (&rasterised, &self.raster, self.points.live()) {
                (Some(group), Some(raster), _) => {
                    pass.set_pipeline(&raster.resolve);
                    pass.set_bind_group(1, group, &[]);
                    pass.draw(0..3, 0..1);
                }
                (None, _, Some(b)) => {
                    pass.set_pipeline(&self.points_pipeline);
                    pass.set_vertex_buffer(0, b.slice(..));
                    pass.draw(0..6, 0..n_points);
                }
                _ => {}
            }
            if let (Some(b), Some((group, _, _))) = (self.image_quad.live(), &self.image_group) {
                pass.set_pipeline(&self.image_pipeline);
                pass.set_bind_group(1, group, &[]);
                pass.set_vertex_buffer(0, b.slice(..));
                pass.draw(0..self.image_quad.count, 0..1);
            }
            if let Some(b) = self.lines.live() {
                pass.set_pipeline(&self.lines_pipeline);
                pass.set_vertex_buffer(0, b.slice(..));
                pass.draw(0..self.lines.count, 0..1);
            }
        }
        self.queue.submit([encoder.finish()]);
        match &self.targets {
            Some(t) => &t.color_view,
            None => unreachable!("ensure_targets just made them"),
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

/// Shuffles a cloud (deterministically) so that any prefix of it is a uniform sample, for
/// [`View::point_budget`].
pub fn shuffle_points(points: &mut [PointVertex]) {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    points.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed));
}

/// Vertex normals of a triangle mesh (area-weighted face normals, normalised).
pub fn vertex_normals(positions: &[Vec3], faces: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| i as usize);
        if a >= positions.len() || b >= positions.len() || c >= positions.len() {
            continue;
        }
        let face = (positions[b] - positions[a]).cross(positions[c] - positions[a]);
        n[a] += face;
        n[b] += face;
        n[c] += face;
    }
    n.into_iter().map(|v| v.normalize_or_zero()).collect()
}

/// Lines of a square grid of `half_extent` around `centre` on the plane ⟂ `up`.
pub fn grid_lines(
    centre: Vec3,
    up: Vec3,
    half_extent: f32,
    step: f32,
    color: u32,
) -> Vec<LineVertex> {
    let a = up.any_orthonormal_vector();
    let b = up.cross(a);
    let n = (half_extent / step).floor() as i32;
    let mut v = Vec::with_capacity((4 * (2 * n + 1)) as usize);
    for i in -n..=n {
        let o = i as f32 * step;
        for (dir, across) in [(a, b), (b, a)] {
            v.push(LineVertex {
                position: (centre + across * o - dir * half_extent).to_array(),
                color,
            });
            v.push(LineVertex {
                position: (centre + across * o + dir * half_extent).to_array(),
                color,
            });
        }
    }
    v
}
