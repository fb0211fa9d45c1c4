//! Integration tests of cde-core's public API (one test binary, so the library links once for all of them).

mod fixtures;
mod replay_files;
mod replay_sampling;
