//! The one error type of `cde-core`.

use std::path::PathBuf;

/// Everything that can go wrong in `cde-core`, phrased in the domain's words.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An action had the wrong number of components for the env.
    #[error("action has {got} components but the env expects {expected} (dx, dy, dz, gripper for the CDE tasks)")]
    ActionLength {
        /// The env's action dimension.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An action component was NaN or infinite; it is refused before it reaches the physics.
    #[error("action component {index} is {value}, which is not finite; check the policy's output for NaNs")]
    NonFiniteAction {
        /// Index of the first non-finite component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// A task id that is not in the registry.
    #[error("unknown task `{id}`; valid tasks are: {valid}")]
    UnknownTask {
        /// The id that was asked for.
        id: String,
        /// The registered ids, comma-separated.
        valid: String,
    },
    /// A buffer's length does not match the image or mask size it claims.
    #[error("{what}: expected {expected} bytes for {width}x{height}x{channels}, got {got}")]
    BufferSize {
        /// What was being built (`image`, `mask`, ...).
        what: &'static str,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Channels (1 for masks).
        channels: u32,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// Two images or masks that must have the same size do not.
    #[error("size mismatch: {left_width}x{left_height} vs {right_width}x{right_height}")]
    SizeMismatch {
        /// Width of the first operand.
        left_width: u32,
        /// Height of the first operand.
        left_height: u32,
        /// Width of the second operand.
        right_width: u32,
        /// Height of the second operand.
        right_height: u32,
    },
    /// An image with a channel count this operation does not support.
    #[error("unsupported channel count {channels} (expected 1, 3 or 4)")]
    Channels {
        /// The channel count found.
        channels: u32,
    },
    /// Encoding or decoding a PNG failed.
    #[error("png {path}: {message}")]
    Png {
        /// The file.
        path: PathBuf,
        /// What the `image` crate said.
        message: String,
    },
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A configuration value is invalid; the message names the field and the valid values.
    #[error("config field `{field}`: {message}")]
    Config {
        /// Dotted path of the field, e.g. `replay.capacity`.
        field: String,
        /// What is wrong and what would be valid.
        message: String,
    },
    /// A mask source failed (bad spec, an external segmenter that died, ...).
    #[error("mask source: {0}")]
    MaskSource(String),
    /// Naming the concepts failed (an LLM that did not answer, an unreadable answer cache, ...).
    #[error("concepts: {0}")]
    Concepts(#[from] crate::concepts::ConceptError),
    /// The replay buffer refused an episode, a file or a sample request.
    #[error("replay: {0}")]
    Replay(#[from] crate::replay::ReplayError),
    /// A DrQ-v2 schedule string did not parse.
    #[error("schedule: {0}")]
    Schedule(#[from] crate::schedule::ScheduleError),
    /// An env implementation failed (physics, rendering, ...).
    #[error("env: {0}")]
    Env(#[source] Box<dyn std::error::Error + Send + Sync>),
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// A config error for `field`.
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config { field: field.into(), message: message.into() }
    }
}

/// `Result` with [`Error`] as the default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
