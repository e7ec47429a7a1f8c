//! GPU buffers that grow to fit the geometry they are given and remember how many elements they
//! hold, so that the viewer re-uploads a changed cloud or mesh without reallocating each frame.

use bytemuck::Pod;
use eframe::wgpu;
use eframe::wgpu::util::DeviceExt;

/// A buffer that grows to fit and remembers how many elements it holds.
pub(super) struct Stream {
    pub(super) buffer: Option<wgpu::Buffer>,
    pub(super) capacity: u64,
    pub(super) count: u32,
    pub(super) usage: wgpu::BufferUsages,
    pub(super) label: &'static str,
}

impl Stream {
    pub(super) fn new(label: &'static str, usage: wgpu::BufferUsages) -> Self {
        Self {
            buffer: None,
            capacity: 0,
            count: 0,
            usage: usage | wgpu::BufferUsages::COPY_DST,
            label,
        }
    }

    pub(super) fn upload<T: Pod>(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        data: &[T],
    ) {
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

    pub(super) fn live(&self) -> Option<&wgpu::Buffer> {
        self.buffer.as_ref().filter(|_| self.count > 0)
    }
}
