//! The error type of `cde-envs`.

/// Everything that can go wrong while building or running a task env.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An env config value is out of range; the message names the field and what would be valid.
    #[error("env config field `{field}`: {message}")]
    Config {
        /// Dotted path of the field, e.g. `camera.fovy_deg`.
        field: &'static str,
        /// What is wrong and what would be valid.
        message: String,
    },
    /// The renderer handed to an env draws frames of another size than the env's camera config.
    #[error(
        "the renderer draws {renderer_width}x{renderer_height} frames but the env camera is {camera_width}x{camera_height}; build the renderer with the camera's size"
    )]
    RendererSize {
        /// Renderer frame width.
        renderer_width: u32,
        /// Renderer frame height.
        renderer_height: u32,
        /// Configured camera width.
        camera_width: u32,
        /// Configured camera height.
        camera_height: u32,
    },
    /// `render = true` in the config but no renderer was given (or the reverse).
    #[error(
        "config has render = {render} but {given} renderer was given; pass a renderer or set render = false"
    )]
    RendererMissing {
        /// The config's `render` flag.
        render: bool,
        /// "no" or "a".
        given: &'static str,
    },
    /// The renderer failed (mesh upload, draw, readback).
    #[error("renderer: {0}")]
    Render(#[from] cde_render::Error),
    /// A vectorised call got the wrong number of actions or seeds.
    #[error("{what}: got {got} for {expected} envs")]
    BatchSize {
        /// What was passed (`actions`, `seeds`).
        what: &'static str,
        /// Number of envs.
        expected: usize,
        /// Number passed.
        got: usize,
    },
    /// An env index outside `0..num_envs`.
    #[error("env index {index} is out of range for {num_envs} envs")]
    EnvIndex {
        /// The index asked for.
        index: usize,
        /// Number of envs.
        num_envs: usize,
    },
    /// `step` was called on an env that was never reset.
    #[error("step called before reset; call reset(seed) first")]
    NotReset,
    /// A `VecEnv` needs at least one env.
    #[error("a vectorised env needs at least one env")]
    EmptyBatch,
}

/// `Result` with [`Error`] as the default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<Error> for cde_core::Error {
    fn from(err: Error) -> Self {
        cde_core::Error::Env(Box::new(err))
    }
}
