//! The five CDE tasks for Python: the Rust half of the `cde_rs` Gymnasium package.
//!
//! `cde-py` owns the boundary between Python and `cde-envs`: env kwargs to an
//! [`cde_envs::EnvConfig`] ([`env_config`]), observations packed into the flat C-order buffers
//! numpy wraps without a per-pixel loop ([`ObsArrays`], [`StepArrays`]), the process's shared
//! renderer ([`shared_renderer`]), the env sessions behind the Python classes ([`EnvSession`],
//! [`VecSession`], which does Gymnasium's next-step autoreset while keeping every step one
//! [`cde_envs::BatchEnv`] batch), and which Python exception each Rust error raises
//! ([`Error::kind`]). It never simulates or renders anything itself, and it holds no Gymnasium
//! logic beyond autoreset: spaces, seeding and info dicts live in the Python package
//! (`cde-py/python/cde_rs`).
//!
//! The PyO3 module `cde_rs._native` is behind the `python` feature, off by default: the
//! workspace builds and tests this crate as plain Rust, with no Python headers, libpython or
//! pyo3. `maturin build` switches the feature on (`cde-py/pyproject.toml`).
//!
//! ```
//! let cfg = cde_py::env_config(r#"{"episode_steps": 100, "shaping": "dense", "image_size": 64}"#)?;
//! assert_eq!(cfg.episode_steps, Some(100));
//! assert_eq!((cfg.camera.width, cfg.camera.height), (64, 64));
//! // An unknown kwarg names itself and the valid ones.
//! let err = cde_py::env_config(r#"{"episode_length": 100}"#).unwrap_err();
//! assert!(err.to_string().contains("unknown field `episode_length`"));
//! # Ok::<(), cde_py::Error>(())
//! ```
#![deny(missing_docs)]

mod arrays;
mod config;
mod error;
#[cfg(feature = "python")]
mod python;
mod renderer;
mod session;

pub use arrays::{ObsArrays, StepArrays};
pub use config::env_config;
pub use error::{Error, ErrorKind, Result};
pub use renderer::shared_renderer;
pub use session::{EnvSession, VecSession};
