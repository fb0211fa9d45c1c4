//! Device objects created once: pipelines, layered render targets, the mesh store, buffers.

use std::num::NonZeroU64;

use crate::batch::{DrawKind, SceneUniform};

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Bytes per texel of both readback targets (Rgba8Unorm and R32Uint).
const TEXEL_BYTES: u32 = 4;
/// Work-group edge of the downsampling compute shader.
pub(crate) const DOWNSAMPLE_GROUP: u32 = 8;

/// Bytes one layer of a readback target occupies in the buffer: rows padded to wgpu's 256-byte
/// copy alignment.
pub(crate) fn layer_bytes(width: u32, height: u32) -> u64 {
    padded_row_bytes(width) as u64 * height as u64
}

pub(crate) fn padded_row_bytes(width: u32) -> u32 {
    (width * TEXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
}

/// A GPU buffer that is replaced by one twice as large (or more) when a write would not fit.
pub(crate) struct GrowingBuffer {
    pub(crate) buffer: wgpu::Buffer,
    label: &'static str,
    usage: wgpu::BufferUsages,
}

impl GrowingBuffer {
    pub(crate) fn new(
        device: &wgpu::Device,
        label: &'static str,
        usage: wgpu::BufferUsages,
        bytes: u64,
    ) -> GrowingBuffer {
        let usage = usage | wgpu::BufferUsages::COPY_DST;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(256),
            usage,
            mapped_at_creation: false,
        });
        GrowingBuffer {
            buffer,
            label,
            usage,
        }
    }

    /// Makes room for `bytes`; true when the buffer was replaced (its contents are then gone and
    /// bind groups that name it are stale).
    pub(crate) fn reserve(&mut self, device: &wgpu::Device, bytes: u64) -> bool {
        if bytes <= self.buffer.size() {
            return false;
        }
        *self = GrowingBuffer::new(device, self.label, self.usage, bytes.next_power_of_two());
        true
    }
}

/// The views one scene renders into: one layer of each target.
pub(crate) struct LayerTargets {
    pub(crate) color: wgpu::TextureView,
    pub(crate) ids: wgpu::TextureView,
    pub(crate) depth: wgpu::TextureView,
}

/// The supersampling resolve: a compute pass from the double-size targets into the outputs.
pub(crate) struct Downsample {
    pub(crate) pipeline: wgpu::ComputePipeline,
    pub(crate) bind_group: wgpu::BindGroup,
}

/// Device objects created once: pipelines, targets, uniform and readback buffers.
pub(crate) struct Gpu {
    /// The scene pipelines, one per [`DrawKind`] in its order: back or front faces culled (the
    /// latter for instances whose transform mirrors), and the texture's pattern.
    pub(crate) pipelines: [wgpu::RenderPipeline; DrawKind::COUNT],
    pub(crate) scene_uniforms: wgpu::Buffer,
    pub(crate) scene_layout: wgpu::BindGroupLayout,
    pub(crate) uniform_stride: u32,
    pub(crate) layers: Vec<LayerTargets>,
    /// The textures that are copied out: the render targets, or the downsampled ones.
    pub(crate) color_output: wgpu::Texture,
    pub(crate) id_output: wgpu::Texture,
    pub(crate) downsample: Option<Downsample>,
    pub(crate) readback: wgpu::Buffer,
}

impl Gpu {
    /// Targets for `max_batch` scenes of `width x height` pixels, rendered at `supersample` times
    /// that size.
    pub(crate) fn new(
        device: &wgpu::Device,
        width: u32,
        height: u32,
        supersample: u32,
        max_batch: u32,
    ) -> Gpu {
        let alignment = device.limits().min_uniform_buffer_offset_alignment;
        let uniform_stride = (size_of::<SceneUniform>() as u32).next_multiple_of(alignment);
        let scene_uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cde-render scene uniforms"),
            size: uniform_stride as u64 * max_batch as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let storage = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let scene_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("cde-render scene"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: NonZeroU64::new(size_of::<SceneUniform>() as u64),
                    },
                    count: None,
                },
                // Mesh vertices.
                storage(1),
                // Instance data.
                storage(2),
            ],
        });
        let shader = device.create_shader_module(wgpu::include_wgsl!("shaders/scene.wgsl"));
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("cde-render scene"),
            bind_group_layouts: &[Some(&scene_layout)],
            immediate_size: 0,
        });
        let pipelines = std::array::from_fn(|index| {
            scene_pipeline(device, &layout, &shader, DrawKind::from_index(index))
        });

        let (layers, factor) = (max_batch, supersample);
        let attachment = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let (render_usage, output_usage) = if factor == 1 {
            (
                attachment | wgpu::TextureUsages::COPY_SRC,
                attachment | wgpu::TextureUsages::COPY_SRC,
            )
        } else {
            (
                attachment | wgpu::TextureUsages::TEXTURE_BINDING,
                wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_SRC,
            )
        };
        let target = |label, format, usage, scale| {
            layered_texture(
                device,
                label,
                format,
                width * scale,
                height * scale,
                layers,
                usage,
            )
        };
        let color_target = target("cde-render colour", COLOR_FORMAT, render_usage, factor);
        let id_target = target("cde-render ids", ID_FORMAT, render_usage, factor);
        let depth_target = target("cde-render depth", DEPTH_FORMAT, attachment, factor);
        let layer_view = |texture: &wgpu::Texture, layer| {
            texture.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2),
                base_array_layer: layer,
                array_layer_count: Some(1),
                ..Default::default()
            })
        };
        let layer_targets = (0..layers)
            .map(|layer| LayerTargets {
                color: layer_view(&color_target, layer),
                ids: layer_view(&id_target, layer),
                depth: layer_view(&depth_target, layer),
            })
            .collect();

        let (color_output, id_output, downsample) = if factor == 1 {
            (color_target, id_target, None)
        } else {
            let color_output = target("cde-render colour out", COLOR_FORMAT, output_usage, 1);
            let id_output = target("cde-render ids out", ID_FORMAT, output_usage, 1);
            let downsample = downsample(
                device,
                [&color_target, &id_target, &color_output, &id_output],
            );
            (color_output, id_output, Some(downsample))
        };

        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cde-render readback"),
            size: 2 * layers as u64 * layer_bytes(width, height),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Gpu {
            pipelines,
            scene_uniforms,
            scene_layout,
            uniform_stride,
            layers: layer_targets,
            color_output,
            id_output,
            downsample,
            readback,
        }
    }
    /// Binds the per-scene uniforms with the current vertex and instance buffers; made again
    /// whenever one of them is replaced by a larger one.
    pub(crate) fn scene_bind_group(
        &self,
        device: &wgpu::Device,
        vertices: &wgpu::Buffer,
        instances: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("cde-render scene"),
            layout: &self.scene_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &self.scene_uniforms,
                        offset: 0,
                        size: NonZeroU64::new(size_of::<SceneUniform>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: vertices.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: instances.as_entire_binding(),
                },
            ],
        })
    }
}

fn layered_texture(
    device: &wgpu::Device,
    label: &str,
    format: wgpu::TextureFormat,
    width: u32,
    height: u32,
    layers: u32,
    usage: wgpu::TextureUsages,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: layers,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

fn scene_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    shader: &wgpu::ShaderModule,
    kind: DrawKind,
) -> wgpu::RenderPipeline {
    let cull = if kind.mirrored {
        wgpu::Face::Front
    } else {
        wgpu::Face::Back
    };
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("cde-render scene"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            // The shader pulls vertices and instances from storage buffers.
            buffers: &[],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: Some(cull),
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Greater),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some(if kind.texture == 0 {
                "fs_flat"
            } else {
                "fs_textured"
            }),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &[("TEXTURE", f64::from(kind.texture))],
                ..Default::default()
            },
            targets: &[
                Some(wgpu::ColorTargetState {
                    format: COLOR_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                }),
                Some(wgpu::ColorTargetState {
                    format: ID_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                }),
            ],
        }),
        multiview_mask: None,
        cache: None,
    })
}

/// `[fine colour, fine ids, output colour, output ids]` → the downsampling pipeline bound to them.
fn downsample(
    device: &wgpu::Device,
    [fine_color, fine_ids, out_color, out_ids]: [&wgpu::Texture; 4],
) -> Downsample {
    let array_view = |texture: &wgpu::Texture| {
        texture.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        })
    };
    let texture_entry = |binding, sample_type| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Texture {
            sample_type,
            view_dimension: wgpu::TextureViewDimension::D2Array,
            multisampled: false,
        },
        count: None,
    };
    let storage_entry = |binding, format| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::StorageTexture {
            access: wgpu::StorageTextureAccess::WriteOnly,
            format,
            view_dimension: wgpu::TextureViewDimension::D2Array,
        },
        count: None,
    };
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("cde-render downsample"),
        entries: &[
            texture_entry(0, wgpu::TextureSampleType::Float { filterable: false }),
            texture_entry(1, wgpu::TextureSampleType::Uint),
            storage_entry(2, COLOR_FORMAT),
            storage_entry(3, ID_FORMAT),
        ],
    });
    let views = [fine_color, fine_ids, out_color, out_ids].map(array_view);
    let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("cde-render downsample"),
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(&views[0]),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::TextureView(&views[1]),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::TextureView(&views[2]),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: wgpu::BindingResource::TextureView(&views[3]),
            },
        ],
    });
    let shader = device.create_shader_module(wgpu::include_wgsl!("shaders/downsample.wgsl"));
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("cde-render downsample"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("cde-render downsample"),
        layout: Some(&pipeline_layout),
        module: &shader,
        entry_point: Some("downsample"),
        compilation_options: Default::default(),
        cache: None,
    });
    Downsample {
        pipeline,
        bind_group,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_padded_to_the_copy_alignment() {
        assert_eq!(padded_row_bytes(84), 512);
        assert_eq!(padded_row_bytes(64), 256);
        assert_eq!(layer_bytes(84, 84), 512 * 84);
    }
}
