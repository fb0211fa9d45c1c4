//! One renderer per frame size for the whole Python process, shared by every env built there.

use std::sync::{Arc, Mutex};

use cde_render::{Renderer, RendererBuilder};

use crate::error::Result;

/// Scenes a shared renderer takes per batch unless a vector env needs more.
const DEFAULT_MAX_BATCH: u32 = 64;

static RENDERERS: Mutex<Vec<Arc<Renderer>>> = Mutex::new(Vec::new());

/// The process's renderer for `width x height` frames taking batches of at least `batch` scenes,
/// built on first use (a GPU if there is one, else lavapipe). A larger batch than any renderer
/// of that size takes builds a new one, which later calls then get.
///
/// # Errors
///
/// No graphics adapter, or a size or batch the renderer refuses (batches above 256).
pub fn shared_renderer(width: u32, height: u32, batch: usize) -> Result<Arc<Renderer>> {
    let mut renderers = RENDERERS
        .lock()
        .expect("no thread panics while holding the renderer list");
    if let Some(renderer) = renderers
        .iter()
        .find(|r| r.width() == width && r.height() == height && r.max_batch() as usize >= batch)
    {
        return Ok(renderer.clone());
    }
    let max_batch = u32::try_from(batch)
        .unwrap_or(u32::MAX)
        .max(DEFAULT_MAX_BATCH);
    let renderer = Arc::new(
        RendererBuilder::new()
            .size(width, height)
            .max_batch(max_batch)
            .build()?,
    );
    renderers.retain(|r| r.width() != width || r.height() != height);
    renderers.push(renderer.clone());
    Ok(renderer)
}
