//! The wgpu device, its pipelines and render targets, and the batched render itself.
//!
//! Layout of a batch: scene `i` is drawn into layer `i` of 2D-array targets (colour, id, depth),
//! each layer in its own render pass with the same full-layer viewport, all passes in one command
//! buffer and one submission; one copy per target brings all layers into one mapped buffer.
//! Every scene is rasterized with identical coordinates whatever its place in the batch, which is
//! what makes a batch byte-identical to single renders. (A tall atlas with one viewport per scene
//! is not: the viewport offset is added in f32 before snapping to the sub-pixel grid, so rounding
//! depends on the offset.)

use std::num::NonZeroU64;
use std::sync::{Arc, Mutex, mpsc};

use bytemuck::{Pod, Zeroable};
use cde_core::Image;
use glam::{Mat3, Mat4};

use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::mesh::{MeshDesc, MeshId, Vertex};
use crate::scene::Scene;

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Bytes per texel of both readback targets (Rgba8Unorm and R32Uint).
const TEXEL_BYTES: u32 = 4;
/// wgpu's limit on texture array layers that every adapter grants.
const MAX_BATCH_LIMIT: u32 = 256;
/// Work-group edge of the downsampling compute shader.
const DOWNSAMPLE_GROUP: u32 = 8;

/// Settings for a [`Renderer`]; `build` opens the device.
///
/// ```no_run
/// let renderer = cde_render::RendererBuilder::new().size(84, 84).supersample(2).max_batch(64).build()?;
/// # Ok::<(), cde_render::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct RendererBuilder {
    width: u32,
    height: u32,
    supersample: u32,
    max_batch: u32,
    background: [f32; 3],
}

impl Default for RendererBuilder {
    fn default() -> Self {
        RendererBuilder::new()
    }
}

impl RendererBuilder {
    /// 84x84 images (the CDE wrist camera), no supersampling, batches of up to 64 scenes,
    /// dark grey background.
    pub fn new() -> RendererBuilder {
        RendererBuilder { width: 84, height: 84, supersample: 1, max_batch: 64, background: [0.15, 0.15, 0.17] }
    }

    /// Output image size in pixels.
    pub fn size(mut self, width: u32, height: u32) -> RendererBuilder {
        self.width = width;
        self.height = height;
        self
    }

    /// 1: one sample per pixel. 2: render at twice the size and average each 2x2 block (smoother
    /// edges; ids take the block's most frequent id). About 4x the rasterization work.
    pub fn supersample(mut self, factor: u32) -> RendererBuilder {
        self.supersample = factor;
        self
    }

    /// Most scenes one `render_batch` call takes (1..=256). Targets and buffers are allocated for
    /// this many up front; memory is about `max_batch * width * height * 12` bytes (x4 when
    /// supersampling).
    pub fn max_batch(mut self, max_batch: u32) -> RendererBuilder {
        self.max_batch = max_batch;
        self
    }

    /// Colour of pixels no object covers (their id is 0), each channel 0..1.
    pub fn background(mut self, rgb: [f32; 3]) -> RendererBuilder {
        self.background = rgb;
        self
    }

    /// Picks an adapter (a GPU if there is one, else Mesa's lavapipe), opens a device and creates
    /// pipelines, targets and buffers.
    pub fn build(self) -> Result<Renderer> {
        self.validate()?;
        let backends = (wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12).with_env();
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let adapter = adapters
            .into_iter()
            .max_by_key(|adapter| adapter_rank(&adapter.get_info()))
            .ok_or_else(|| Error::NoAdapter { backends: format!("{backends:?}") })?;
        let info = adapter.get_info();
        tracing::info!(
            adapter = %info.name,
            backend = ?info.backend,
            device_type = ?info.device_type,
            driver = %info.driver,
            driver_info = %info.driver_info,
            "cde-render picked its adapter"
        );
        if info.device_type == wgpu::DeviceType::Cpu {
            tracing::info!("cde-render is rasterizing on the CPU (software Vulkan)");
        }
        let limits = self.required_limits(&adapter, &info.name)?;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("cde-render"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|error| Error::RequestDevice { adapter: info.name.clone(), message: error.to_string() })?;
        // Every call below and in `Renderer` runs inside error scopes; anything that still escapes
        // (a driver problem) is logged instead of wgpu's default of panicking on the spot.
        device.on_uncaptured_error(Arc::new(|error| tracing::error!(%error, "cde-render: uncaptured wgpu error")));

        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let gpu = Gpu::new(&device, &self);
        let meshes = MeshStore::new(&device);
        let instance_capacity = self.max_batch as u64 * 64;
        let instances = create_instance_buffer(&device, instance_capacity);
        check_scopes(out_of_memory, validation, "renderer setup")?;

        Ok(Renderer {
            adapter_info: info,
            width: self.width,
            height: self.height,
            supersample: self.supersample,
            max_batch: self.max_batch,
            background: self.background,
            device,
            queue,
            state: Mutex::new(State {
                meshes,
                instances,
                instance_capacity,
                scratch: Scratch { uniform_stride: gpu.uniform_stride as usize, ..Scratch::default() },
            }),
            gpu,
        })
    }

    fn validate(&self) -> Result<()> {
        let invalid = |reason: String| Err(Error::InvalidConfig { reason });
        if self.width == 0 || self.height == 0 {
            return invalid(format!("size {}x{} is empty", self.width, self.height));
        }
        if !matches!(self.supersample, 1 | 2) {
            return invalid(format!("supersample is {}; use 1 (off) or 2", self.supersample));
        }
        if !(1..=MAX_BATCH_LIMIT).contains(&self.max_batch) {
            return invalid(format!("max_batch is {}; it must lie in 1..={MAX_BATCH_LIMIT}", self.max_batch));
        }
        if !self.background.iter().all(|c| c.is_finite()) {
            return invalid(format!("background {:?} is not finite", self.background));
        }
        Ok(())
    }

    /// WebGPU's downlevel limits, raised where the targets need more; an error names the setting
    /// to reduce when the adapter cannot provide them.
    fn required_limits(&self, adapter: &wgpu::Adapter, adapter_name: &str) -> Result<wgpu::Limits> {
        let available = adapter.limits();
        let side = self.width.max(self.height) * self.supersample;
        let readback_bytes = 2 * self.max_batch as u64 * layer_bytes(self.width, self.height);
        let too_big = |what: String| {
            Err(Error::InvalidConfig { reason: format!("{what}, more than adapter `{adapter_name}` supports") })
        };
        if side > available.max_texture_dimension_2d {
            return too_big(format!("targets of {side} pixels a side (size x supersample)"));
        }
        if self.max_batch > available.max_texture_array_layers {
            return too_big(format!("max_batch {}", self.max_batch));
        }
        if readback_bytes > available.max_buffer_size {
            return too_big(format!("a readback buffer of {readback_bytes} bytes (max_batch x size)"));
        }
        let defaults = wgpu::Limits::downlevel_defaults();
        Ok(wgpu::Limits {
            max_texture_dimension_2d: defaults.max_texture_dimension_2d.max(side),
            max_texture_array_layers: defaults.max_texture_array_layers.max(self.max_batch),
            max_buffer_size: defaults.max_buffer_size.max(readback_bytes),
            min_uniform_buffer_offset_alignment: available.min_uniform_buffer_offset_alignment,
            ..defaults
        })
    }
}

/// A real GPU first, then a virtual one, then the CPU; Vulkan before other backends.
fn adapter_rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let device = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    };
    (device, u8::from(info.backend == wgpu::Backend::Vulkan))
}

/// Bytes one layer of a readback target occupies in the buffer: rows padded to wgpu's 256-byte
/// copy alignment.
fn layer_bytes(width: u32, height: u32) -> u64 {
    padded_row_bytes(width) as u64 * height as u64
}

fn padded_row_bytes(width: u32) -> u32 {
    (width * TEXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
}

/// A headless rasterizer: upload meshes once, then render scenes, one or a batch at a time.
///
/// One device per process is the intended use (software drivers leak per device): share one
/// renderer, it is `Send + Sync`. Calls are serialized internally.
pub struct Renderer {
    adapter_info: wgpu::AdapterInfo,
    width: u32,
    height: u32,
    supersample: u32,
    max_batch: u32,
    background: [f32; 3],
    device: wgpu::Device,
    queue: wgpu::Queue,
    gpu: Gpu,
    state: Mutex<State>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter_info())
            .field("width", &self.width)
            .field("height", &self.height)
            .field("supersample", &self.supersample)
            .field("max_batch", &self.max_batch)
            .finish_non_exhaustive()
    }
}

impl Renderer {
    /// The adapter in use, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu, llvmpipe)`.
    pub fn adapter_info(&self) -> String {
        let info = &self.adapter_info;
        format!("{} ({:?}, {:?}, {})", info.name, info.backend, info.device_type, info.driver)
    }

    /// Whether the adapter is a software rasterizer (lavapipe) rather than a GPU.
    pub fn is_software(&self) -> bool {
        self.adapter_info.device_type == wgpu::DeviceType::Cpu
    }

    /// Output image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Output image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The supersampling factor (1 or 2).
    pub fn supersample(&self) -> u32 {
        self.supersample
    }

    /// Most scenes one `render_batch` call takes.
    pub fn max_batch(&self) -> u32 {
        self.max_batch
    }

    /// The wgpu device, for code that wants to share it (e.g. to keep frames on the GPU).
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The wgpu queue that goes with [`Renderer::device`].
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// How many meshes have been uploaded; their ids are `0..mesh_count()`.
    pub fn mesh_count(&self) -> u32 {
        self.lock().meshes.ranges.len() as u32
    }

    /// Tessellates a primitive and stores it on the device; do this once per shape, at scene
    /// build time, and refer to it from any number of instances.
    pub fn upload_mesh(&self, mesh: &MeshDesc) -> Result<MeshId> {
        let data = mesh.tessellate()?;
        let mut state = self.lock();
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let id = state.meshes.push(&self.device, &self.queue, &data.vertices, &data.indices);
        check_scopes(out_of_memory, validation, "mesh upload")?;
        Ok(id)
    }

    /// Renders one scene.
    pub fn render(&self, scene: &Scene) -> Result<Frame> {
        let mut frames = self.render_batch(std::slice::from_ref(scene))?;
        Ok(frames.pop().expect("a batch of one scene gives one frame"))
    }

    /// Renders scenes in one submission and reads them back with one copy per target. Frame `i`
    /// is byte-for-byte what `render(&scenes[i])` gives.
    pub fn render_batch(&self, scenes: &[Scene]) -> Result<Vec<Frame>> {
        if scenes.is_empty() {
            return Ok(Vec::new());
        }
        if scenes.len() > self.max_batch as usize {
            return Err(Error::BatchTooLarge { got: scenes.len(), max_batch: self.max_batch });
        }
        let mut state = self.lock();
        let state = &mut *state;
        state.scratch.prepare(scenes, state.meshes.ranges.len() as u32, self.width as f32 / self.height as f32)?;

        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let instance_count = state.scratch.instances.len() as u64;
        if instance_count > state.instance_capacity {
            state.instance_capacity = instance_count.next_power_of_two();
            state.instances = create_instance_buffer(&self.device, state.instance_capacity);
        }
        self.queue.write_buffer(&self.gpu.scene_uniforms, 0, &state.scratch.uniforms);
        if instance_count > 0 {
            self.queue.write_buffer(&state.instances, 0, bytemuck::cast_slice(&state.scratch.instances));
        }
        let commands = self.encode(scenes.len() as u32, state);
        let submission = self.queue.submit([commands]);
        check_scopes(out_of_memory, validation, "render")?;

        let frames = self.read_back(scenes.len() as u32, submission)?;
        Ok(frames)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("renderer state is not poisoned: no render panics while holding it")
    }

    fn encode(&self, scene_count: u32, state: &State) -> wgpu::CommandBuffer {
        let gpu = &self.gpu;
        let mut encoder = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("cde-render batch") });
        let [red, green, blue] = self.background.map(f64::from);
        for layer in 0..scene_count {
            let targets = &gpu.layers[layer as usize];
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("cde-render scene"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &targets.color,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color { r: red, g: green, b: blue, a: 1.0 }),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &targets.ids,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT), store: wgpu::StoreOp::Store },
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.depth,
                    // Reversed depth: 0 is the far plane.
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(0.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            let draws = &state.scratch.draws[state.scratch.scene_draws[layer as usize].clone()];
            if draws.is_empty() {
                continue;
            }
            pass.set_bind_group(0, &gpu.scene_bind_group, &[layer * gpu.uniform_stride]);
            pass.set_vertex_buffer(0, state.meshes.vertices.slice(..));
            pass.set_vertex_buffer(1, state.instances.slice(..));
            pass.set_index_buffer(state.meshes.indices.slice(..), wgpu::IndexFormat::Uint32);
            let mut mirrored = None;
            for draw in draws {
                if mirrored != Some(draw.mirrored) {
                    mirrored = Some(draw.mirrored);
                    pass.set_pipeline(if draw.mirrored { &gpu.mirrored_pipeline } else { &gpu.pipeline });
                }
                let mesh = state.meshes.ranges[draw.mesh as usize];
                pass.draw_indexed(mesh.first_index..mesh.first_index + mesh.index_count, mesh.base_vertex, draw.instances.clone());
            }
        }
        if let Some(downsample) = &gpu.downsample {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("cde-render downsample"), timestamp_writes: None });
            pass.set_pipeline(&downsample.pipeline);
            pass.set_bind_group(0, &downsample.bind_group, &[]);
            pass.dispatch_workgroups(self.width.div_ceil(DOWNSAMPLE_GROUP), self.height.div_ceil(DOWNSAMPLE_GROUP), scene_count);
        }
        let layer_bytes = layer_bytes(self.width, self.height);
        let extent = wgpu::Extent3d { width: self.width, height: self.height, depth_or_array_layers: scene_count };
        for (texture, offset) in [(&gpu.color_output, 0), (&gpu.id_output, scene_count as u64 * layer_bytes)] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo {
                    buffer: &gpu.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(padded_row_bytes(self.width)),
                        rows_per_image: Some(self.height),
                    },
                },
                extent,
            );
        }
        encoder.finish()
    }

    fn read_back(&self, scene_count: u32, submission: wgpu::SubmissionIndex) -> Result<Vec<Frame>> {
        let layer_bytes = layer_bytes(self.width, self.height);
        let used = 2 * scene_count as u64 * layer_bytes;
        let (sender, receiver) = mpsc::channel();
        self.gpu.readback.map_async(wgpu::MapMode::Read, ..used, move |result| {
            // The receiver outlives the poll below; a send can only fail if it is gone.
            let _ = sender.send(result);
        });
        self.device
            .poll(wgpu::PollType::Wait { submission_index: Some(submission), timeout: None })
            .map_err(|error| Error::Readback { message: error.to_string() })?;
        receiver
            .recv()
            .map_err(|_| Error::Readback { message: "the map callback was dropped without running".into() })?
            .map_err(|error| Error::Readback { message: error.to_string() })?;

        let frames = {
            let mapped = self
                .gpu
                .readback
                .get_mapped_range(..used)
                .map_err(|error| Error::Readback { message: error.to_string() })?;
            let (colors, ids) = mapped.split_at((scene_count as u64 * layer_bytes) as usize);
            (0..scene_count as usize)
                .map(|layer| {
                    let range = layer * layer_bytes as usize..(layer + 1) * layer_bytes as usize;
                    self.decode(&colors[range.clone()], &ids[range])
                })
                .collect()
        };
        self.gpu.readback.unmap();
        Ok(frames)
    }

    /// One layer of the readback buffer (padded rows of RGBA and of u32 ids) into a frame.
    fn decode(&self, colors: &[u8], ids: &[u8]) -> Frame {
        let (width, height) = (self.width as usize, self.height as usize);
        let row_bytes = padded_row_bytes(self.width) as usize;
        let mut rgb = Vec::with_capacity(width * height * 3);
        let mut frame_ids = Vec::with_capacity(width * height);
        for row in 0..height {
            let colors = &colors[row * row_bytes..][..width * 4];
            for pixel in colors.chunks_exact(4) {
                rgb.extend_from_slice(&pixel[..3]);
            }
            let ids = &ids[row * row_bytes..][..width * 4];
            // The shader writes u16 ids into a u32 target: the high half is always zero.
            frame_ids.extend(ids.chunks_exact(4).map(|id| u16::from_le_bytes([id[0], id[1]])));
        }
        let rgb = Image::from_raw(self.width, self.height, 3, rgb).expect("rgb holds width x height x 3 bytes by construction");
        Frame { rgb, ids: frame_ids }
    }
}

/// Pops the two scopes pushed for an operation (innermost first) and turns a captured error into
/// [`Error::Gpu`].
fn check_scopes(out_of_memory: wgpu::ErrorScopeGuard, validation: wgpu::ErrorScopeGuard, during: &'static str) -> Result<()> {
    let out_of_memory = pollster::block_on(out_of_memory.pop());
    let validation = pollster::block_on(validation.pop());
    match out_of_memory.or(validation) {
        Some(error) => Err(Error::Gpu { during, message: error.to_string() }),
        None => Ok(()),
    }
}

/// Per-scene uniforms, as `SceneUniform` in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SceneUniform {
    clip_from_world: [[f32; 4]; 4],
    camera_position: [f32; 4],
    light_direction: [f32; 4],
    light_color_ambient: [f32; 4],
}

/// Per-instance vertex data, locations 2..=10 in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct InstanceRaw {
    world_from_local: [[f32; 4]; 4],
    /// Inverse transpose of the linear part, columns padded to vec4.
    normal_from_local: [[f32; 4]; 3],
    material: [f32; 4],
    object_id: u32,
    _padding: [u32; 3],
}

/// One draw call: all instances of one mesh in one scene with the same handedness.
#[derive(Clone, Debug)]
struct Draw {
    mesh: u32,
    mirrored: bool,
    instances: std::ops::Range<u32>,
}

/// CPU-side buffers rebuilt each batch; kept between calls so a steady state allocates nothing.
#[derive(Default)]
struct Scratch {
    uniforms: Vec<u8>,
    instances: Vec<InstanceRaw>,
    draws: Vec<Draw>,
    /// For each scene, its range in `draws`.
    scene_draws: Vec<std::ops::Range<usize>>,
    /// Sort keys of one scene's instances: (mirrored, mesh, index in the scene).
    order: Vec<(bool, u32, u32)>,
    uniform_stride: usize,
}

impl Scratch {
    /// Validates every scene and lays out uniforms, instances and draws. Each scene's instances
    /// are grouped by mesh in a fixed order that depends on that scene alone.
    fn prepare(&mut self, scenes: &[Scene], mesh_count: u32, aspect: f32) -> Result<()> {
        self.uniforms.clear();
        self.instances.clear();
        self.draws.clear();
        self.scene_draws.clear();
        for (scene_index, scene) in scenes.iter().enumerate() {
            if let Some(reason) = scene.camera.problem() {
                return Err(Error::InvalidCamera { scene: scene_index, reason });
            }
            if let Some(reason) = scene.light.problem() {
                return Err(Error::InvalidLight { scene: scene_index, reason });
            }
            let uniform = SceneUniform {
                clip_from_world: scene.camera.clip_from_world(aspect).to_cols_array_2d(),
                camera_position: scene.camera.position().extend(1.0).to_array(),
                light_direction: scene.light.direction.normalize().extend(0.0).to_array(),
                light_color_ambient: [scene.light.color[0], scene.light.color[1], scene.light.color[2], scene.light.ambient],
            };
            let start = self.uniforms.len();
            self.uniforms.extend_from_slice(bytemuck::bytes_of(&uniform));
            self.uniforms.resize(start + self.uniform_stride, 0);

            self.order.clear();
            for (instance_index, instance) in scene.instances.iter().enumerate() {
                let mesh = instance.mesh.index();
                if mesh >= mesh_count {
                    return Err(Error::UnknownMesh { scene: scene_index, instance: instance_index, mesh, uploaded: mesh_count });
                }
                if !instance.world_from_local.is_finite() {
                    return Err(Error::NonFiniteTransform { scene: scene_index, instance: instance_index });
                }
                let material = instance.material;
                if !material.color.iter().all(|c| c.is_finite()) || !material.specular.is_finite() {
                    return Err(Error::NonFiniteMaterial { scene: scene_index, instance: instance_index });
                }
                let mirrored = Mat3::from_mat4(instance.world_from_local).determinant() < 0.0;
                self.order.push((mirrored, mesh, instance_index as u32));
            }
            self.order.sort_unstable();

            let first_draw = self.draws.len();
            for &(mirrored, mesh, instance_index) in &self.order {
                let instance = &scene.instances[instance_index as usize];
                let slot = self.instances.len() as u32;
                self.instances.push(instance_raw(instance.world_from_local, instance.material, instance.object_id));
                match self.draws[first_draw..].last_mut() {
                    Some(draw) if draw.mesh == mesh && draw.mirrored == mirrored => draw.instances.end = slot + 1,
                    _ => self.draws.push(Draw { mesh, mirrored, instances: slot..slot + 1 }),
                }
            }
            self.scene_draws.push(first_draw..self.draws.len());
        }
        Ok(())
    }
}

fn instance_raw(world_from_local: Mat4, material: crate::scene::Material, object_id: u16) -> InstanceRaw {
    let linear = Mat3::from_mat4(world_from_local);
    // A collapsed transform (zero scale) covers no pixels; any finite normal matrix will do.
    let normal_from_local = if linear.determinant().abs() > f32::MIN_POSITIVE {
        linear.inverse().transpose()
    } else {
        Mat3::ZERO
    };
    let column = |v: glam::Vec3| v.extend(0.0).to_array();
    InstanceRaw {
        world_from_local: world_from_local.to_cols_array_2d(),
        normal_from_local: [column(normal_from_local.x_axis), column(normal_from_local.y_axis), column(normal_from_local.z_axis)],
        material: [material.color[0], material.color[1], material.color[2], material.specular],
        object_id: u32::from(object_id),
        _padding: [0; 3],
    }
}

fn create_instance_buffer(device: &wgpu::Device, capacity: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("cde-render instances"),
        size: capacity * std::mem::size_of::<InstanceRaw>() as u64,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Everything the renderer mutates: meshes, the instance buffer, scratch space.
struct State {
    meshes: MeshStore,
    instances: wgpu::Buffer,
    /// Capacity of `instances`, in instances.
    instance_capacity: u64,
    scratch: Scratch,
}

#[derive(Clone, Copy, Debug)]
struct MeshRange {
    first_index: u32,
    index_count: u32,
    base_vertex: i32,
}

/// All meshes in one vertex and one index buffer, grown by doubling, so a pass binds them once.
struct MeshStore {
    ranges: Vec<MeshRange>,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    /// CPU copies, to refill the buffers when they grow.
    all_vertices: Vec<Vertex>,
    all_indices: Vec<u32>,
}

impl MeshStore {
    const INITIAL_VERTICES: u64 = 1 << 14;
    const INITIAL_INDICES: u64 = 1 << 15;

    fn new(device: &wgpu::Device) -> MeshStore {
        MeshStore {
            ranges: Vec::new(),
            vertices: mesh_buffer(device, "cde-render vertices", Self::INITIAL_VERTICES * size_of::<Vertex>() as u64, wgpu::BufferUsages::VERTEX),
            indices: mesh_buffer(device, "cde-render indices", Self::INITIAL_INDICES * 4, wgpu::BufferUsages::INDEX),
            all_vertices: Vec::new(),
            all_indices: Vec::new(),
        }
    }

    fn push(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, vertices: &[Vertex], indices: &[u32]) -> MeshId {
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
            self.vertices = mesh_buffer(device, "cde-render vertices", size, wgpu::BufferUsages::VERTEX);
            queue.write_buffer(&self.vertices, 0, bytemuck::cast_slice(&self.all_vertices));
        } else {
            queue.write_buffer(&self.vertices, vertex_offset as u64 * vertex_bytes, bytemuck::cast_slice(vertices));
        }
        if self.all_indices.len() as u64 * 4 > self.indices.size() {
            let size = (self.all_indices.len() as u64).next_power_of_two() * 4;
            self.indices = mesh_buffer(device, "cde-render indices", size, wgpu::BufferUsages::INDEX);
            queue.write_buffer(&self.indices, 0, bytemuck::cast_slice(&self.all_indices));
        } else {
            queue.write_buffer(&self.indices, index_offset as u64 * 4, bytemuck::cast_slice(indices));
        }
        id
    }
}

fn mesh_buffer(device: &wgpu::Device, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage: usage | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false })
}

/// The views one scene renders into: one layer of each target.
struct LayerTargets {
    color: wgpu::TextureView,
    ids: wgpu::TextureView,
    depth: wgpu::TextureView,
}

/// The supersampling resolve: a compute pass from the double-size targets into the outputs.
struct Downsample {
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
}

/// Device objects created once: pipelines, targets, uniform and readback buffers.
struct Gpu {
    pipeline: wgpu::RenderPipeline,
    /// The same pipeline culling the other face, for instances whose transform mirrors.
    mirrored_pipeline: wgpu::RenderPipeline,
    scene_uniforms: wgpu::Buffer,
    scene_bind_group: wgpu::BindGroup,
    uniform_stride: u32,
    layers: Vec<LayerTargets>,
    /// The textures that are copied out: the render targets, or the downsampled ones.
    color_output: wgpu::Texture,
    id_output: wgpu::Texture,
    downsample: Option<Downsample>,
    readback: wgpu::Buffer,
}

impl Gpu {
    fn new(device: &wgpu::Device, config: &RendererBuilder) -> Gpu {
        let alignment = device.limits().min_uniform_buffer_offset_alignment;
        let uniform_stride = (size_of::<SceneUniform>() as u32).next_multiple_of(alignment);
        let scene_uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cde-render scene uniforms"),
            size: uniform_stride as u64 * config.max_batch as u64,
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

        let (width, height, layers) = (config.width, config.height, config.max_batch);
        let factor = config.supersample;
        let attachment = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let (render_usage, output_usage) = if factor == 1 {
            (attachment | wgpu::TextureUsages::COPY_SRC, attachment | wgpu::TextureUsages::COPY_SRC)
        } else {
            (attachment | wgpu::TextureUsages::TEXTURE_BINDING, wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_SRC)
        };
        let target = |label, format, usage, scale| layered_texture(device, label, format, width * scale, height * scale, layers, usage);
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
            let downsample = downsample(device, [&color_target, &id_target, &color_output, &id_output]);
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
        size: wgpu::Extent3d { width, height, depth_or_array_layers: layers },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

fn scene_pipeline(device: &wgpu::Device, layout: &wgpu::PipelineLayout, shader: &wgpu::ShaderModule, cull: wgpu::Face) -> wgpu::RenderPipeline {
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
                Some(wgpu::ColorTargetState { format: COLOR_FORMAT, blend: None, write_mask: wgpu::ColorWrites::ALL }),
                Some(wgpu::ColorTargetState { format: ID_FORMAT, blend: None, write_mask: wgpu::ColorWrites::ALL }),
            ],
        }),
        multiview_mask: None,
        cache: None,
    })
}

/// `[fine colour, fine ids, output colour, output ids]` → the downsampling pipeline bound to them.
fn downsample(device: &wgpu::Device, [fine_color, fine_ids, out_color, out_ids]: [&wgpu::Texture; 4]) -> Downsample {
    let array_view = |texture: &wgpu::Texture| {
        texture.create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2Array), ..Default::default() })
    };
    let texture_entry = |binding, sample_type| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Texture { sample_type, view_dimension: wgpu::TextureViewDimension::D2Array, multisampled: false },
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
            wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&views[0]) },
            wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&views[1]) },
            wgpu::BindGroupEntry { binding: 2, resource: wgpu::BindingResource::TextureView(&views[2]) },
            wgpu::BindGroupEntry { binding: 3, resource: wgpu::BindingResource::TextureView(&views[3]) },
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
    Downsample { pipeline, bind_group }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Camera, Instance, Material};
    use glam::Vec3;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn renderer_can_be_shared_between_threads() {
        assert_send_sync::<Renderer>();
    }

    #[test]
    fn rows_are_padded_to_the_copy_alignment() {
        assert_eq!(padded_row_bytes(84), 512);
        assert_eq!(padded_row_bytes(64), 256);
        assert_eq!(layer_bytes(84, 84), 512 * 84);
    }

    #[test]
    fn gpus_outrank_software_and_vulkan_outranks_gl() {
        let info = wgpu::AdapterInfo::new;
        let gpu = adapter_rank(&info(wgpu::DeviceType::DiscreteGpu, wgpu::Backend::Gl));
        let lavapipe = adapter_rank(&info(wgpu::DeviceType::Cpu, wgpu::Backend::Vulkan));
        let llvmpipe = adapter_rank(&info(wgpu::DeviceType::Cpu, wgpu::Backend::Gl));
        assert!(gpu > lavapipe && lavapipe > llvmpipe);
    }

    #[test]
    fn bad_builder_settings_are_refused_before_touching_the_gpu() {
        for (builder, needle) in [
            (RendererBuilder::new().size(0, 84), "empty"),
            (RendererBuilder::new().supersample(3), "supersample"),
            (RendererBuilder::new().max_batch(0), "max_batch"),
            (RendererBuilder::new().max_batch(257), "max_batch"),
            (RendererBuilder::new().background([f32::NAN, 0.0, 0.0]), "background"),
        ] {
            let message = builder.validate().unwrap_err().to_string();
            assert!(message.contains(needle), "{message:?} should mention {needle:?}");
        }
    }

    fn scene_with(instances: Vec<Instance>) -> Scene {
        let mut scene = Scene::new(Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y));
        scene.instances = instances;
        scene
    }

    #[test]
    fn instances_are_grouped_by_handedness_then_mesh_in_a_fixed_order() {
        let at = |x: f32| Mat4::from_translation(Vec3::new(x, 0.0, 0.0));
        let mirror = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
        let instance = |mesh, transform| Instance::new(MeshId::from_index(mesh), transform, Material::default(), 1);
        let scene = scene_with(vec![instance(1, at(0.0)), instance(0, at(1.0)), instance(1, mirror), instance(1, at(2.0))]);
        let mut scratch = Scratch { uniform_stride: 256, ..Default::default() };
        scratch.prepare(&[scene.clone(), scene], 2, 1.0).unwrap();
        let summary: Vec<(u32, bool, std::ops::Range<u32>)> =
            scratch.draws.iter().map(|d| (d.mesh, d.mirrored, d.instances.clone())).collect();
        assert_eq!(
            summary,
            vec![(0, false, 0..1), (1, false, 1..3), (1, true, 3..4), (0, false, 4..5), (1, false, 5..7), (1, true, 7..8)]
        );
        assert_eq!(scratch.scene_draws, vec![0..3, 3..6]);
        assert_eq!(scratch.uniforms.len(), 512);
        // Instance order within a mesh group follows the scene's order.
        assert_eq!(scratch.instances[1].world_from_local[3][0], 0.0);
        assert_eq!(scratch.instances[2].world_from_local[3][0], 2.0);
    }

    #[test]
    fn scenes_are_validated_with_their_position_in_the_batch() {
        let good = scene_with(vec![Instance::new(MeshId::from_index(0), Mat4::IDENTITY, Material::default(), 1)]);
        let mut scratch = Scratch { uniform_stride: 256, ..Default::default() };
        let unknown = scene_with(vec![Instance::new(MeshId::from_index(3), Mat4::IDENTITY, Material::default(), 1)]);
        match scratch.prepare(&[good.clone(), unknown], 1, 1.0) {
            Err(Error::UnknownMesh { scene: 1, instance: 0, mesh: 3, uploaded: 1 }) => {}
            other => panic!("expected UnknownMesh, got {other:?}"),
        }
        let mut nan = good.clone();
        nan.instances[0].world_from_local.w_axis.x = f32::NAN;
        assert!(matches!(scratch.prepare(&[nan], 1, 1.0), Err(Error::NonFiniteTransform { scene: 0, instance: 0 })));
        let mut blind = good;
        blind.camera.fovy_deg = 0.0;
        assert!(matches!(scratch.prepare(&[blind], 1, 1.0), Err(Error::InvalidCamera { scene: 0, .. })));
    }
}
