//! Integration tests of cde-agents through its public API only.

mod checkpoint;
mod collection;
mod common;
mod determinism;
mod dot_env;
mod fingerprint;
mod gate;
mod learning;
mod policy;
mod shapes;
mod wgpu;
