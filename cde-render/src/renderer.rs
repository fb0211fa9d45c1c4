//! The wgpu device, its pipelines and render targets, and the batched render itself.
//!
//! Layout of a batch: scene `i` is drawn into layer `i` of 2D-array targets (colour, id, depth),
//! each layer in its own render pass with the same full-layer viewport, all passes in one command
//! buffer and one submission; one copy per target brings all layers into one mapped buffer.
//! Every scene is rasterized with identical coordinates whatever its place in the batch, which is
//! what makes a batch byte-identical to single renders. (A tall atlas with one viewport per scene
//! is not: the viewport offset is added in f32 before snapping to the sub-pixel grid, so rounding
//! depends on the offset.) Within a pass a scene is one draw per `batch::DrawKind` it uses.

use std::sync::{Arc, Mutex, mpsc};

use cde_core::Image;

use crate::batch::{InstanceRaw, Scratch};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::gpu::{DOWNSAMPLE_GROUP, Gpu, GrowingBuffer, layer_bytes, padded_row_bytes};
use crate::mesh::{MeshCatalog, MeshDesc, MeshId, Vertex};
use crate::scene::Scene;

/// wgpu's limit on texture array layers that every adapter grants.
const MAX_BATCH_LIMIT: u32 = 256;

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
        RendererBuilder {
            width: 84,
            height: 84,
            supersample: 1,
            max_batch: 64,
            background: [0.15, 0.15, 0.17],
        }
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
        let backends =
            (wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12).with_env();
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let adapter = adapters
            .into_iter()
            .max_by_key(|adapter| adapter_rank(&adapter.get_info()))
            .ok_or_else(|| Error::NoAdapter {
                backends: format!("{backends:?}"),
            })?;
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
        if !adapter
            .get_downlevel_capabilities()
            .flags
            .contains(wgpu::DownlevelFlags::VERTEX_STORAGE)
        {
            return Err(Error::RequestDevice {
                adapter: info.name.clone(),
                message: "vertex shaders cannot read storage buffers on this adapter".into(),
            });
        }
        let limits = self.required_limits(&adapter, &info.name)?;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("cde-render"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|error| Error::RequestDevice {
            adapter: info.name.clone(),
            message: error.to_string(),
        })?;
        // Every call below and in `Renderer` runs inside error scopes; anything that still escapes
        // (a driver problem) is logged instead of wgpu's default of panicking on the spot.
        device.on_uncaptured_error(Arc::new(
            |error| tracing::error!(%error, "cde-render: uncaptured wgpu error"),
        ));

        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let gpu = Gpu::new(
            &device,
            self.width,
            self.height,
            self.supersample,
            self.max_batch,
        );
        let storage = wgpu::BufferUsages::STORAGE;
        let vertices = GrowingBuffer::new(&device, "cde-render vertices", storage, 1 << 20);
        let instances = GrowingBuffer::new(
            &device,
            "cde-render instances",
            storage,
            self.max_batch as u64 * 128 * size_of::<InstanceRaw>() as u64,
        );
        let indices = GrowingBuffer::new(
            &device,
            "cde-render indices",
            wgpu::BufferUsages::INDEX,
            self.max_batch as u64 * (1 << 16),
        );
        let bind_group = gpu.scene_bind_group(&device, &vertices.buffer, &instances.buffer);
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
                catalog: MeshCatalog::default(),
                vertices,
                instances,
                indices,
                bind_group,
                scratch: Scratch::new(gpu.uniform_stride as usize),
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
            return invalid(format!(
                "supersample is {}; use 1 (off) or 2",
                self.supersample
            ));
        }
        if !(1..=MAX_BATCH_LIMIT).contains(&self.max_batch) {
            return invalid(format!(
                "max_batch is {}; it must lie in 1..={MAX_BATCH_LIMIT}",
                self.max_batch
            ));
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
            Err(Error::InvalidConfig {
                reason: format!("{what}, more than adapter `{adapter_name}` supports"),
            })
        };
        if side > available.max_texture_dimension_2d {
            return too_big(format!(
                "targets of {side} pixels a side (size x supersample)"
            ));
        }
        if self.max_batch > available.max_texture_array_layers {
            return too_big(format!("max_batch {}", self.max_batch));
        }
        if readback_bytes > available.max_buffer_size {
            return too_big(format!(
                "a readback buffer of {readback_bytes} bytes (max_batch x size)"
            ));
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
        format!(
            "{} ({:?}, {:?}, {})",
            info.name, info.backend, info.device_type, info.driver
        )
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
        self.lock().catalog.meshes.len() as u32
    }

    /// Tessellates a primitive and stores it on the device; do this once per shape, at scene
    /// build time, and refer to it from any number of instances.
    pub fn upload_mesh(&self, mesh: &MeshDesc) -> Result<MeshId> {
        let data = mesh.tessellate()?;
        let mut state = self.lock();
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let state = &mut *state;
        let first_vertex = state.catalog.vertices.len() as u64;
        let id = state.catalog.add(data);
        let vertex_bytes = size_of::<Vertex>() as u64;
        let vertices = &state.catalog.vertices;
        if state
            .vertices
            .reserve(&self.device, vertices.len() as u64 * vertex_bytes)
        {
            self.queue
                .write_buffer(&state.vertices.buffer, 0, bytemuck::cast_slice(vertices));
            state.bind_group = self.gpu.scene_bind_group(
                &self.device,
                &state.vertices.buffer,
                &state.instances.buffer,
            );
        } else {
            let new = &vertices[first_vertex as usize..];
            self.queue.write_buffer(
                &state.vertices.buffer,
                first_vertex * vertex_bytes,
                bytemuck::cast_slice(new),
            );
        }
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
            return Err(Error::BatchTooLarge {
                got: scenes.len(),
                max_batch: self.max_batch,
            });
        }
        let mut state = self.lock();
        let state = &mut *state;
        state.scratch.prepare(
            scenes,
            &state.catalog,
            self.width as f32 / self.height as f32,
        )?;

        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let instances: &[u8] = bytemuck::cast_slice(&state.scratch.instances);
        let indices: &[u8] = bytemuck::cast_slice(&state.scratch.indices);
        if state
            .instances
            .reserve(&self.device, instances.len() as u64)
        {
            state.bind_group = self.gpu.scene_bind_group(
                &self.device,
                &state.vertices.buffer,
                &state.instances.buffer,
            );
        }
        state.indices.reserve(&self.device, indices.len() as u64);
        self.queue
            .write_buffer(&self.gpu.scene_uniforms, 0, &state.scratch.uniforms);
        if !instances.is_empty() {
            self.queue
                .write_buffer(&state.instances.buffer, 0, instances);
            self.queue.write_buffer(&state.indices.buffer, 0, indices);
        }
        let commands = self.encode(scenes.len() as u32, state);
        let submission = self.queue.submit([commands]);
        check_scopes(out_of_memory, validation, "render")?;

        let frames = self.read_back(scenes.len() as u32, submission)?;
        Ok(frames)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state
            .lock()
            .expect("renderer state is not poisoned: no render panics while holding it")
    }

    fn encode(&self, scene_count: u32, state: &State) -> wgpu::CommandBuffer {
        let gpu = &self.gpu;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("cde-render batch"),
            });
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
                            load: wgpu::LoadOp::Clear(wgpu::Color {
                                r: red,
                                g: green,
                                b: blue,
                                a: 1.0,
                            }),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &targets.ids,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.depth,
                    // Reversed depth: 0 is the far plane.
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            let draws = &state.scratch.draws[layer as usize];
            if draws.iter().all(|draw| draw.is_empty()) {
                continue;
            }
            pass.set_bind_group(0, &state.bind_group, &[layer * gpu.uniform_stride]);
            pass.set_index_buffer(state.indices.buffer.slice(..), wgpu::IndexFormat::Uint32);
            for (draw, pipeline) in draws.iter().zip(&gpu.pipelines) {
                if !draw.is_empty() {
                    pass.set_pipeline(pipeline);
                    pass.draw_indexed(draw.clone(), 0, 0..1);
                }
            }
        }
        if let Some(downsample) = &gpu.downsample {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("cde-render downsample"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&downsample.pipeline);
            pass.set_bind_group(0, &downsample.bind_group, &[]);
            pass.dispatch_workgroups(
                self.width.div_ceil(DOWNSAMPLE_GROUP),
                self.height.div_ceil(DOWNSAMPLE_GROUP),
                scene_count,
            );
        }
        let layer_bytes = layer_bytes(self.width, self.height);
        let extent = wgpu::Extent3d {
            width: self.width,
            height: self.height,
            depth_or_array_layers: scene_count,
        };
        for (texture, offset) in [
            (&gpu.color_output, 0),
            (&gpu.id_output, scene_count as u64 * layer_bytes),
        ] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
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
        self.gpu
            .readback
            .map_async(wgpu::MapMode::Read, ..used, move |result| {
                // The receiver outlives the poll below; a send can only fail if it is gone.
                let _ = sender.send(result);
            });
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(submission),
                timeout: None,
            })
            .map_err(|error| Error::Readback {
                message: error.to_string(),
            })?;
        receiver
            .recv()
            .map_err(|_| Error::Readback {
                message: "the map callback was dropped without running".into(),
            })?
            .map_err(|error| Error::Readback {
                message: error.to_string(),
            })?;

        let frames = {
            let mapped = self
                .gpu
                .readback
                .get_mapped_range(..used)
                .map_err(|error| Error::Readback {
                    message: error.to_string(),
                })?;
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
        let mut rgb = vec![0; width * height * 3];
        let mut frame_ids = vec![0; width * height];
        let rows = rgb
            .chunks_exact_mut(width * 3)
            .zip(frame_ids.chunks_exact_mut(width));
        for (row, (rgb_row, id_row)) in rows.enumerate() {
            let colors = &colors[row * row_bytes..][..width * 4];
            for (out, pixel) in rgb_row.chunks_exact_mut(3).zip(colors.chunks_exact(4)) {
                out.copy_from_slice(&pixel[..3]);
            }
            // The shader writes u16 ids into a u32 target: the high half is always zero.
            let ids = &ids[row * row_bytes..][..width * 4];
            for (out, id) in id_row.iter_mut().zip(ids.chunks_exact(4)) {
                *out = u16::from_le_bytes([id[0], id[1]]);
            }
        }
        let rgb = Image::from_raw(self.width, self.height, 3, rgb)
            .expect("rgb holds width x height x 3 bytes by construction");
        Frame {
            rgb,
            ids: frame_ids,
        }
    }
}
/// Pops the two scopes pushed for an operation (innermost first) and turns a captured error into
/// [`Error::Gpu`].
fn check_scopes(
    out_of_memory: wgpu::ErrorScopeGuard,
    validation: wgpu::ErrorScopeGuard,
    during: &'static str,
) -> Result<()> {
    let out_of_memory = pollster::block_on(out_of_memory.pop());
    let validation = pollster::block_on(validation.pop());
    match out_of_memory.or(validation) {
        Some(error) => Err(Error::Gpu {
            during,
            message: error.to_string(),
        }),
        None => Ok(()),
    }
}

/// Everything the renderer mutates: the meshes, the per-batch buffers, scratch space.
struct State {
    catalog: MeshCatalog,
    /// Every mesh's vertices (`catalog.vertices` on the GPU).
    vertices: GrowingBuffer,
    /// The batch's visible instances.
    instances: GrowingBuffer,
    /// The batch's index lists.
    indices: GrowingBuffer,
    /// Uniforms, vertices and instances, bound for the scene pipelines.
    bind_group: wgpu::BindGroup,
    scratch: Scratch,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn renderer_can_be_shared_between_threads() {
        assert_send_sync::<Renderer>();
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
            (
                RendererBuilder::new().background([f32::NAN, 0.0, 0.0]),
                "background",
            ),
        ] {
            let message = builder.validate().unwrap_err().to_string();
            assert!(
                message.contains(needle),
                "{message:?} should mention {needle:?}"
            );
        }
    }
}
