//! Device objects created once: pipelines, layered render targets, the mesh store, buffers.

use std::num::NonZeroU64;

use crate::batch::{InstanceRaw, SceneUniform};
use crate::mesh::{MeshId, Vertex};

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

pub(crate) fn create_instance_buffer(device: &wgpu::Device, capacity: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("cde-render instances"),
        size: capacity * std::mem::size_of::<InstanceRaw>() as u64,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct MeshRange {
    pub(crate) first_index: u32,
    pub(crate) index_count: u32,
    pub(crate) base_vertex: i32,
}

/// All meshes in one vertex and one index buffer, grown by doubling, so a pass binds them once.
pub(crate) struct MeshStore {
    pub(crate) ranges: Vec<MeshRange>,
    pub(crate) vertices: wgpu::Buffer,
    pub(crate) indices: wgpu::Buffer,
    /// CPU copies, to refill the buffers when they grow.
    all_vertices: Vec<Vertex>,
    all_indices: Vec<u32>,
}

impl MeshStore {
    const INITIAL_VERTICES: u64 = 1 << 14;
    const INITIAL_INDICES: u64 = 1 << 15;

    pub(crate) fn new(device: &wgpu::Device) -> MeshStore {
        MeshStore {
            ranges: Vec::new(),
            vertices: mesh_buffer(
                device,
                "cde-render vertices",
                Self::INITIAL_VERTICES * size_of::<Vertex>() as u64,
                wgpu::BufferUsages::VERTEX,
            ),
            indices: mesh_buffer(
                device,
                "cde-render indices",
                Self::INITIAL_INDICES * 4,
                wgpu::BufferUsages::INDEX,
            ),
            all_vertices: Vec::new(),
            all_indices: Vec::new(),
        }
    }

    pub(crate) fn push(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        vertices: &[Vertex],
        indices: &[u32],
    ) -> MeshId {
        let id = MeshId::from_index(self.ranges.len() as u32);
        self.ranges.push(MeshRange {
            first_index: self.all_indices.len() as u32,
            index_count: indices.len() as u32,
            base_vertex: self.all_vertices.len() as i32,
        });
        let (vertex_offset, index_offset) = (self.all_vertices.len(), self.all_indices.len());
        self.all_vertices.extend_from_slice(vertices);
        self.all_indices.extend_from_slice(indices);
        let vertex_bytes = size_of::<Vertex>() as u64;
        if self.all_vertices.len() as u64 * vertex_bytes > self.vertices.size() {
            let size = (self.all_vertices.len() as u64).next_power_of_two() * vertex_bytes;
            self.vertices = mesh_buffer(
                device,
                "cde-render vertices",
                size,
                wgpu::BufferUsages::VERTEX,
            );
            queue.write_buffer(&self.vertices, 0, bytemuck::cast_slice(&self.all_vertices));
        } else {
            queue.write_buffer(
                &self.vertices,
                vertex_offset as u64 * vertex_bytes,
                bytemuck::cast_slice(vertices),
            );
        }
        if self.all_indices.len() as u64 * 4 > self.indices.size() {
            let size = (self.all_indices.len() as u64).next_power_of_two() * 4;
            self.indices = mesh_buffer(
                device,
                "cde-render indices",
                size,
                wgpu::BufferUsages::INDEX,
            );
            queue.write_buffer(&self.indices, 0, bytemuck::cast_slice(&self.all_indices));
        } else {
            queue.write_buffer(
                &self.indices,
                index_offset as u64 * 4,
                bytemuck::cast_slice(indices),
            );
        }
        id
    }
}

fn mesh_buffer(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: usage | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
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
    pub(crate) pipeline: wgpu::RenderPipeline,
    /// The same pipeline culling the other face, for instances whose transform mirrors.
    pub(crate) mirrored_pipeline: wgpu::RenderPipeline,
    pub(crate) scene_uniforms: wgpu::Buffer,
    pub(crate) scene_bind_group: wgpu::BindGroup,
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
        let scene_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("cde-render scene"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: NonZeroU64::new(size_of::<SceneUniform>() as u64),
                },
                count: None,
            }],
        });
        let scene_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("cde-render scene"),
            layout: &scene_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &scene_uniforms,
                    offset: 0,
                    size: NonZeroU64::new(size_of::<SceneUniform>() as u64),
                }),
            }],
        });
        let shader = device.create_shader_module(wgpu::include_wgsl!("shaders/scene.wgsl"));
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("cde-render scene"),
            bind_group_layouts: &[Some(&scene_layout)],
            immediate_size: 0,
        });
        let pipeline = scene_pipeline(device, &layout, &shader, wgpu::Face::Back);
        let mirrored_pipeline = scene_pipeline(device, &layout, &shader, wgpu::Face::Front);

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
            pipeline,
            mirrored_pipeline,
            scene_uniforms,
            scene_bind_group,
            uniform_stride,
            layers: layer_targets,
            color_output,
            id_output,
            downsample,
            readback,
        }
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
    cull: wgpu::Face,
) -> wgpu::RenderPipeline {
    let vertex_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    let instance_attributes = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
        6 => Float32x4, 7 => Float32x4, 8 => Float32x4,
        9 => Float32x4,
        10 => Uint32,
    ];
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("cde-render scene"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[
                Some(wgpu::VertexBufferLayout {
                    array_stride: size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &vertex_attributes,
                }),
                Some(wgpu::VertexBufferLayout {
                    array_stride: size_of::<InstanceRaw>() as u64,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &instance_attributes,
                }),
            ],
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
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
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
