//! The CDE-rs training loop and tools as a library; the `xtask` binary (`cargo xtask ...`) is a
//! thin command line over it.
//!
//! A program of its own trains an exploration method it defines (an
//! [`Exploration`](cde_agents::Exploration)) on the five tasks with [`Trainer`], and gets the run
//! directory `xtask train` writes: `config.toml` (the method's name in `user_methods`),
//! `train.csv` (its metrics as `NAME/...` columns), `eval.csv`, TensorBoard events, GIFs, the
//! replay and checkpoints, which `xtask plot` and `xtask report` read like any other run
//! (labelled `rgb+NAME`). `examples/train_rnd.rs` trains plain RND on Knob this way.
//!
//! - [`train`]: DrQ-v2's `train.py` around CDE-rs ([`Trainer`], [`UserMethod`], evaluation,
//!   checkpoints, resuming);
//! - [`config`]: the layered run configuration ([`TrainConfig`]: preset, TOML file, overrides);
//! - [`plot`], [`report`], [`sweep`]: figures, the paper's tables, grids of runs;
//! - [`bench`], [`bundle`], [`device`], [`iou`]: timings, the GPU bundle and its check, mask IoU.

pub mod bench;
pub mod bundle;
pub mod config;
mod csvlog;
pub mod device;
pub mod iou;
pub mod plot;
pub mod report;
pub mod stats;
pub mod sweep;
pub mod tensorboard;
pub mod train;
mod video;

pub use config::{Preset, TrainConfig};
pub use train::{MethodContext, Summary, Trainer, UserMethod};

/// Tells mimalloc never to return freed pages to the OS: training allocates the same tensors
/// every update, so its peak is its steady state. Call it first in a program whose global
/// allocator is mimalloc (`cde_bench::use_mimalloc!()`), as `xtask` does; with any other allocator
/// it does nothing.
pub fn keep_freed_memory() {
    /// `mi_option_purge_delay` in mimalloc.h (libmimalloc-sys is pinned); -1 = never purge.
    const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
    // SAFETY: setting an option is a plain store that mimalloc reads on its next purge.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) }
}
