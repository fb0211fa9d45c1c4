//! cde-envs
