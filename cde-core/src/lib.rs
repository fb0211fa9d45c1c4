//! cde-core
