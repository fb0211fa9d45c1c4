//! cde-bench
