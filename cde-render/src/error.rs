//! The one error type of `cde-render`.

/// Everything that can go wrong while building a renderer, uploading meshes or rendering.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// No GPU and no software Vulkan driver could be found when the renderer was built.
    #[error(
        "no graphics adapter found (backends tried: {backends}); on a machine without a GPU \
         install Mesa's software Vulkan driver: `apt-get install mesa-vulkan-drivers libvulkan1` \
         (Debian/Ubuntu); with a GPU, make sure its Vulkan driver (ICD) is installed"
    )]
    NoAdapter {
        /// The wgpu backends that were searched, e.g. `VULKAN`.
        backends: String,
    },
    /// The adapter was found but refused to open a device with what the renderer needs.
    #[error("adapter `{adapter}` cannot open a device for the renderer: {message}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// What wgpu said.
        message: String,
    },
    /// A `RendererBuilder` setting is out of range or exceeds what the adapter supports.
    #[error("invalid renderer configuration: {reason}")]
    InvalidConfig {
        /// What is wrong and which setting to change.
        reason: String,
    },
    /// A `MeshDesc` cannot be turned into a mesh (non-positive size, degenerate hull, ...).
    #[error("invalid mesh: {reason}")]
    InvalidMesh {
        /// What is wrong with the description.
        reason: String,
    },
    /// An instance refers to a mesh id this renderer never handed out.
    #[error(
        "scene {scene}, instance {instance}: mesh id {mesh} was never uploaded to this renderer \
         (it holds {uploaded} meshes, ids 0..{uploaded}); upload it with Renderer::upload_mesh first"
    )]
    UnknownMesh {
        /// Index of the scene in the batch (0 for `render`).
        scene: usize,
        /// Index of the instance in the scene.
        instance: usize,
        /// The unknown mesh id.
        mesh: u32,
        /// How many meshes the renderer holds.
        uploaded: u32,
    },
    /// An instance transform has a NaN or infinite entry.
    #[error(
        "scene {scene}, instance {instance}: world_from_local has a non-finite entry; \
         check the pose the physics produced"
    )]
    NonFiniteTransform {
        /// Index of the scene in the batch.
        scene: usize,
        /// Index of the instance in the scene.
        instance: usize,
    },
    /// A material colour or specular weight is not finite.
    #[error(
        "scene {scene}, instance {instance}: material has a non-finite colour or specular weight"
    )]
    NonFiniteMaterial {
        /// Index of the scene in the batch.
        scene: usize,
        /// Index of the instance in the scene.
        instance: usize,
    },
    /// A texture with a bad parameter (a tile size that is not positive).
    #[error("scene {scene}, instance {instance}: invalid texture: {reason}")]
    InvalidTexture {
        /// Index of the scene in the batch.
        scene: usize,
        /// Index of the instance in the scene.
        instance: usize,
        /// What is wrong.
        reason: String,
    },
    /// A camera that cannot project: bad field of view, clip planes or pose.
    #[error("scene {scene}: invalid camera: {reason}")]
    InvalidCamera {
        /// Index of the scene in the batch.
        scene: usize,
        /// What is wrong.
        reason: String,
    },
    /// Lighting with too many lights, or a light with a zero or non-finite direction, a
    /// non-finite colour or a bad spot cone.
    #[error("scene {scene}: invalid lighting: {reason}")]
    InvalidLight {
        /// Index of the scene in the batch.
        scene: usize,
        /// What is wrong.
        reason: String,
    },
    /// More scenes were passed to `render_batch` than the renderer was built for.
    #[error(
        "batch of {got} scenes exceeds this renderer's max_batch of {max_batch}; \
         build it with RendererBuilder::max_batch({got}) or split the batch"
    )]
    BatchTooLarge {
        /// Scenes passed.
        got: usize,
        /// The renderer's `max_batch`.
        max_batch: u32,
    },
    /// A batch has more visible instances than its index encoding can address (the limit shrinks
    /// as the largest uploaded mesh grows).
    #[error(
        "batch has {visible} visible instances, more than the {limit} that indices can address \
         with this renderer's largest mesh; split the batch or use meshes with fewer vertices"
    )]
    TooManyInstances {
        /// Visible instances in the batch (at the point the limit was hit).
        visible: usize,
        /// The most instances a batch can hold.
        limit: usize,
    },
    /// wgpu reported a validation or out-of-memory error while uploading or rendering.
    #[error("gpu error during {during}: {message}")]
    Gpu {
        /// The operation (`render`, `mesh upload`, ...).
        during: &'static str,
        /// What wgpu said.
        message: String,
    },
    /// Waiting for the GPU or mapping the readback buffer failed.
    #[error("readback failed: {message}")]
    Readback {
        /// What wgpu said.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<Error> for cde_core::Error {
    /// Envs report rendering failures through `cde_core::Error::Env`.
    fn from(error: Error) -> Self {
        cde_core::Error::Env(Box::new(error))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_adapter_message_names_the_package_to_install() {
        let message = Error::NoAdapter {
            backends: "VULKAN".into(),
        }
        .to_string();
        assert!(message.contains("mesa-vulkan-drivers"), "{message}");
        assert!(message.contains("VULKAN"), "{message}");
    }

    #[test]
    fn converts_into_the_core_env_error() {
        let core: cde_core::Error = Error::BatchTooLarge {
            got: 9,
            max_batch: 8,
        }
        .into();
        assert!(matches!(core, cde_core::Error::Env(_)));
        assert!(core.to_string().contains("max_batch"), "{core}");
    }
}
