//! Integration tests of cde-core's public API (one test binary, as STYLE.md asks).

mod fixtures;
mod replay_files;
mod replay_sampling;
