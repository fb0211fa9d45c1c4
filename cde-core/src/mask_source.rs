//! The contract between the envs' ground-truth masks and the masks an agent is given.

use crate::error::Result;
use crate::image::Image;
use crate::mask::Mask;

/// Turns a frame and its ground-truth masks into the masks the agent sees: exact, noisy, VLM-like,
/// or from an external segmenter. The agent never sees ground truth except through this.
pub trait MaskSource: Send {
    /// A short, loggable name with its parameters, e.g. `noise(q=0.10, accuracy=0.90)`.
    fn describe(&self) -> String;
    /// Called at every env reset, before the first frame of the episode (tracking state restarts).
    fn reset(&mut self, episode_seed: u64) -> Result<()>;
    /// The masks for this frame: one per concept, each the size of `rgb`. `ground_truth` holds the
    /// renderer's exact masks, one per concept, in the same order.
    fn masks(&mut self, rgb: &Image, ground_truth: &[Mask]) -> Result<Vec<Mask>>;
}
