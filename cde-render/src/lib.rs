//! cde-render
