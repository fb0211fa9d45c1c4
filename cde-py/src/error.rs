//! The error type of `cde-py` and the Python exception each error becomes.

/// Everything that can go wrong between Python and the envs.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The env kwargs did not parse into an `EnvConfig` (unknown field, wrong type, conflict).
    #[error("env kwargs: {message}")]
    Kwargs {
        /// What is wrong and what would be valid.
        message: String,
    },
    /// A vectorised call got the wrong number of action components.
    #[error(
        "actions: got {got} components for {num_envs} envs of {action_dim} (pass an array of shape ({num_envs}, {action_dim}))"
    )]
    ActionBatch {
        /// Number of envs.
        num_envs: usize,
        /// Components per env.
        action_dim: usize,
        /// Components passed in all.
        got: usize,
    },
    /// A vectorised call got the wrong number of seeds.
    #[error("seeds: got {got} for {num_envs} envs")]
    SeedCount {
        /// Number of envs.
        num_envs: usize,
        /// Seeds passed.
        got: usize,
    },
    /// A partial vector reset left out an env that was never reset.
    #[error("env {index} was never reset; the first reset must give every env a seed")]
    NeverReset {
        /// The env left out.
        index: usize,
    },
    /// One env of a vector env refused its action or failed.
    #[error("env {index}: {source}")]
    InEnv {
        /// Index of the env.
        index: usize,
        /// What it said.
        #[source]
        source: cde_core::Error,
    },
    /// An env, its config or the renderer failed; the message is the Rust one.
    #[error(transparent)]
    Env(#[from] cde_core::Error),
}

/// `Result` with [`Error`] as the default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<cde_envs::Error> for Error {
    fn from(err: cde_envs::Error) -> Self {
        Error::Env(err.into())
    }
}

impl From<cde_render::Error> for Error {
    fn from(err: cde_render::Error) -> Self {
        Error::Env(cde_envs::Error::from(err).into())
    }
}

/// Which Python exception an [`Error`] raises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// `ValueError`: the caller passed something invalid (action, kwargs, seeds, task id).
    Value,
    /// `IndexError`: an env index outside the vector env.
    Index,
    /// `RuntimeError`: the env failed (renderer, order of calls).
    Runtime,
}

impl Error {
    /// The Python exception this error raises.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Kwargs { .. }
            | Error::ActionBatch { .. }
            | Error::SeedCount { .. }
            | Error::NeverReset { .. } => ErrorKind::Value,
            Error::InEnv { source, .. } | Error::Env(source) => core_kind(source),
        }
    }
}

fn core_kind(err: &cde_core::Error) -> ErrorKind {
    match err {
        cde_core::Error::ActionLength { .. }
        | cde_core::Error::NonFiniteAction { .. }
        | cde_core::Error::UnknownTask { .. }
        | cde_core::Error::Config { .. } => ErrorKind::Value,
        cde_core::Error::Env(inner) => match inner.downcast_ref::<cde_envs::Error>() {
            Some(cde_envs::Error::Config { .. })
            | Some(cde_envs::Error::BatchSize { .. })
            | Some(cde_envs::Error::EmptyBatch) => ErrorKind::Value,
            Some(cde_envs::Error::EnvIndex { .. }) => ErrorKind::Index,
            _ => ErrorKind::Runtime,
        },
        _ => ErrorKind::Runtime,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cde_core::Action;

    #[test]
    fn a_nan_action_is_a_value_error_naming_the_index() {
        let err = Error::from(
            Action::new(vec![0.0, f32::NAN, 0.0, 0.0])
                .validate(4)
                .unwrap_err(),
        );
        assert_eq!(err.kind(), ErrorKind::Value);
        assert!(
            err.to_string().contains("action component 1 is NaN"),
            "{err}"
        );
        let err = Error::InEnv {
            index: 3,
            source: Action::new(vec![f32::NAN; 4]).validate(4).unwrap_err(),
        };
        assert_eq!(err.kind(), ErrorKind::Value);
        assert!(
            err.to_string()
                .starts_with("env 3: action component 0 is NaN"),
            "{err}"
        );
    }

    #[test]
    fn env_errors_keep_their_kind_through_cde_core() {
        let config = Error::from(cde_envs::Error::Config {
            field: "episode_steps",
            message: "must be at least 1".into(),
        });
        assert_eq!(config.kind(), ErrorKind::Value);
        assert!(
            config
                .to_string()
                .contains("`episode_steps`: must be at least 1"),
            "{config}"
        );
        assert_eq!(
            Error::from(cde_envs::Error::EnvIndex {
                index: 9,
                num_envs: 2
            })
            .kind(),
            ErrorKind::Index
        );
        assert_eq!(
            Error::from(cde_envs::Error::NotReset).kind(),
            ErrorKind::Runtime
        );
    }
}
