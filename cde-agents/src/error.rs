//! The one error type of `cde-agents`.

use std::path::PathBuf;

/// Everything that can go wrong in `cde-agents`, phrased in the domain's words.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A config field holds a value the agent cannot be built with.
    #[error("invalid agent config: `{field}` {reason}")]
    InvalidConfig {
        /// The field, with its section (`cde.eps`, `drnd.num_targets`, ...).
        field: &'static str,
        /// What is wrong and what would be accepted.
        reason: String,
    },
    /// A config file could not be parsed (unknown field, wrong type, ...).
    #[error("agent config: {message}")]
    ConfigParse {
        /// What serde said.
        message: String,
    },
    /// A replay batch or an observation does not have the shape the config describes.
    #[error("{what}: {reason}")]
    Shape {
        /// What was being checked (`batch.obs`, `act obs`, ...).
        what: &'static str,
        /// Expected and actual sizes.
        reason: String,
    },
    /// The agent needs masks for this call (RGBM input, or CDE whose gate source in this mode is
    /// `given`), but none were passed.
    #[error("{method} needs masks here ({why}); pass them, or set {fix}")]
    MasksRequired {
        /// The method name (`rgbm`, `cde`, ...).
        method: String,
        /// Why the masks are needed.
        why: &'static str,
        /// The config change that would remove the need, if any.
        fix: &'static str,
    },
    /// The gate source in this mode is `clean`, but no clean (ground-truth) pixel counts were
    /// passed (acting) or the batch has none (updating).
    #[error(
        "{method} needs the clean (ground-truth) mask pixel counts here ({why}); pass them, or set {fix}"
    )]
    CleanCountsRequired {
        /// The method name (`cde`, ...).
        method: String,
        /// Where they were missing.
        why: &'static str,
        /// The config change that would remove the need.
        fix: &'static str,
    },
    /// The method has no concept head, so it cannot predict masks.
    #[error("method `{method}` has no concept head, so it predicts no masks (only the cde variants do)")]
    NoConceptHead {
        /// The method name.
        method: String,
    },
    /// The requested device is not compiled in or could not be started.
    #[error("device `{device}` is unavailable: {reason}")]
    DeviceUnavailable {
        /// The device name (`flex`, `wgpu`).
        device: String,
        /// Why.
        reason: String,
    },
    /// A numerical value went NaN or infinite during an update.
    #[error("{what} is not finite ({value}) at update {update}; lower the learning rate or check the batch")]
    NonFinite {
        /// The quantity (`critic_loss`, ...).
        what: String,
        /// Its value.
        value: f64,
        /// Index of the update.
        update: u64,
    },
    /// A checkpoint file is missing, unreadable, corrupt or does not match this agent.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An exploration method (possibly one defined outside this crate) failed.
    #[error("exploration `{name}`: {message}")]
    Exploration {
        /// The method's name.
        name: String,
        /// What went wrong.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn config(field: &'static str, reason: impl Into<String>) -> Error {
        Error::InvalidConfig { field, reason: reason.into() }
    }

    pub(crate) fn shape(what: &'static str, reason: impl Into<String>) -> Error {
        Error::Shape { what, reason: reason.into() }
    }

    pub(crate) fn checkpoint(path: impl Into<PathBuf>, reason: impl Into<String>) -> Error {
        Error::Checkpoint { path: path.into(), reason: reason.into() }
    }
}
