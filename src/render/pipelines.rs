//! The viewport's render pipelines (points as instanced quads, meshes, lines, the frame image),
//! each from its WGSL file in shaders/ with `common.wgsl` prepended.

use std::borrow::Cow;

use eframe::wgpu;

use super::{COLOR_FORMAT, DEPTH_FORMAT};

/// The render pipelines and the image's bind group layout.
pub(super) struct Pipelines {
    pub(super) points: wgpu::RenderPipeline,
    pub(super) mesh: wgpu::RenderPipeline,
    pub(super) lines: wgpu::RenderPipeline,
    pub(super) image: wgpu::RenderPipeline,
    pub(super) image_layout: wgpu::BindGroupLayout,
}

impl Pipelines {
    pub(super) fn new(device: &wgpu::Device, globals_layout: &wgpu::BindGroupLayout) -> Self {
        let image_layout = image_layout(device);
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(globals_layout)],
            immediate_size: 0,
        });
        let image_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("image"),
                bind_group_layouts: &[Some(globals_layout), Some(&image_layout)],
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
                buffers: &vertex_buffer(16, wgpu::VertexStepMode::Instance, &point_attrs),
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
                buffers: &vertex_buffer(32, wgpu::VertexStepMode::Vertex, &mesh_attrs),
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
                buffers: &vertex_buffer(16, wgpu::VertexStepMode::Vertex, &point_attrs),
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
                buffers: &vertex_buffer(20, wgpu::VertexStepMode::Vertex, &image_attrs),
                topology: tri,
                blend: None,
            },
        );
        Self {
            points: points_pipeline,
            mesh: mesh_pipeline,
            lines: lines_pipeline,
            image: image_pipeline,
            image_layout,
        }
    }
}

/// One vertex buffer of `stride` bytes per vertex (or instance).
fn vertex_buffer(
    stride: u64,
    step_mode: wgpu::VertexStepMode,
    attributes: &[wgpu::VertexAttribute],
) -> [Option<wgpu::VertexBufferLayout<'_>>; 1] {
    [Some(wgpu::VertexBufferLayout {
        array_stride: stride,
        step_mode,
        attributes,
    })]
}

/// The frame image's bind group: its texture and a filtering sampler.
fn image_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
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
    })
}

pub(super) fn shader(device: &wgpu::Device, name: &str, body: &str) -> wgpu::ShaderModule {
    let source = format!("{}\n{}", include_str!("../../shaders/common.wgsl"), body);
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(Cow::Owned(source)),
    })
}

pub(super) struct PipelineSpec<'a> {
    pub(super) name: &'a str,
    pub(super) module: &'a wgpu::ShaderModule,
    pub(super) layout: &'a wgpu::PipelineLayout,
    pub(super) buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    pub(super) topology: wgpu::PrimitiveTopology,
    pub(super) blend: Option<wgpu::BlendState>,
}

pub(super) fn pipeline(device: &wgpu::Device, spec: PipelineSpec<'_>) -> wgpu::RenderPipeline {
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
