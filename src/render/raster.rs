//! The compute point rasteriser: every point of the cloud written into a per-pixel buffer with an
//! atomic depth test, then its colour, then resolved into the colour target — faster than
//! instanced quads for millions of points on devices with storage buffers.

use eframe::wgpu;

use super::PointVertex;
use super::pipelines::{PipelineSpec, pipeline, shader};

/// The compute point rasteriser (`shaders/points_raster.wgsl`, `points_resolve.wgsl`) and the
/// per-pixel buffer it draws into.
pub(super) struct Raster {
    pub(super) depth: wgpu::ComputePipeline,
    pub(super) colour: wgpu::ComputePipeline,
    pub(super) resolve: wgpu::RenderPipeline,
    pub(super) points_layout: wgpu::BindGroupLayout,
    pub(super) resolve_layout: wgpu::BindGroupLayout,
    /// Depth keys then colours, 2 × width × height u32, and the size it is for.
    pub(super) buffer: Option<(wgpu::Buffer, [u32; 2])>,
    /// The most points one bind group may hold (the storage binding limit, aligned).
    pub(super) chunk: u64,
    pub(super) max_groups: u32,
    /// The largest storage binding: the per-pixel buffer must fit in one.
    pub(super) max_binding: u64,
}

pub(super) const RASTER_WORKGROUP: u32 = 256;

pub(super) fn storage_entry(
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

/// Whether the device has what the compute raster needs: workgroups of its size and two storage
/// buffers per stage.
fn has_compute_raster(limits: &wgpu::Limits) -> bool {
    limits.max_compute_workgroup_size_x >= RASTER_WORKGROUP
        && limits.max_compute_invocations_per_workgroup >= RASTER_WORKGROUP
        && limits.max_storage_buffers_per_shader_stage >= 2
        && limits.max_compute_workgroups_per_dimension != 0
}

/// The full-screen draw that turns the per-pixel buffer into colour and depth.
fn resolve_pipeline(device: &wgpu::Device, layout: &wgpu::PipelineLayout) -> wgpu::RenderPipeline {
    let module = shader(
        device,
        "points resolve",
        include_str!("../../shaders/points_resolve.wgsl"),
    );
    pipeline(
        device,
        PipelineSpec {
            name: "points resolve",
            module: &module,
            layout,
            buffers: &[],
            topology: wgpu::PrimitiveTopology::TriangleList,
            blend: None,
        },
    )
}

impl Raster {
    /// The compute path where the device has compute shaders with storage buffers, else none (the
    /// instanced quads draw the points).
    pub(super) fn new(
        device: &wgpu::Device,
        globals_layout: &wgpu::BindGroupLayout,
    ) -> Option<Self> {
        let limits = device.limits();
        if !has_compute_raster(&limits) {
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
        let resolve = resolve_pipeline(device, &resolve_pipeline_layout);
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
    pub(super) fn fits(&self, size: [u32; 2]) -> bool {
        8 * u64::from(size[0]) * u64::from(size[1]) <= self.max_binding
    }

    pub(super) fn ensure_buffer(&mut self, device: &wgpu::Device, size: [u32; 2]) -> &wgpu::Buffer {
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
    pub(super) fn rasterise(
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
