//! What the agent sees of the last `frame_stack` steps, for training and evaluation alike.

use anyhow::Result;
use cde_agents::{Agent, GateSource};
use cde_core::{FrameStack, Image, Mask};

/// The pixel count of each ground-truth mask: what the replay keeps of the ground truth, for a
/// visibility gate on the clean masks.
pub(super) fn clean_counts(truth: &[Mask]) -> Vec<u32> {
    truth.iter().map(Mask::count).collect()
}

/// What the agent sees of the last `frame_stack` steps: the frames and the given masks of each,
/// and the clean (ground-truth) pixel counts of the newest. Training and evaluation act through it.
pub(super) struct StackedObservation {
    frames: FrameStack<Image>,
    masks: FrameStack<Vec<Mask>>,
    clean_counts: Vec<u32>,
}

impl StackedObservation {
    pub(super) fn new(frame_stack: usize) -> StackedObservation {
        StackedObservation { frames: FrameStack::new(frame_stack), masks: FrameStack::new(frame_stack), clean_counts: Vec::new() }
    }

    /// Starts an episode: the reset observation fills the whole stack.
    pub(super) fn reset(&mut self, rgb: Image, given: Vec<Mask>, clean_counts: Vec<u32>) {
        self.frames.reset(rgb);
        self.masks.reset(given);
        self.clean_counts = clean_counts;
    }

    /// Adds the observation after a step, dropping the oldest.
    pub(super) fn push(&mut self, rgb: Image, given: Vec<Mask>, clean_counts: Vec<u32>) {
        self.frames.push(rgb);
        self.masks.push(given);
        self.clean_counts = clean_counts;
    }

    /// The stacked frames, `[3K, H, W]`, oldest first.
    pub(super) fn chw(&self) -> Vec<u8> {
        self.frames.to_chw()
    }

    /// The given masks of every stacked frame, `[K, C, H, W]` bytes (0/1): RGBM's extra input
    /// channels, and what a `given` gate counts.
    fn mask_input(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for masks in self.masks.iter() {
            for mask in masks {
                mask.write_bytes(&mut out);
            }
        }
        out
    }

    /// The newest frame's given masks.
    pub(super) fn newest_masks(&self) -> &[Mask] {
        self.masks.latest().map_or(&[], Vec::as_slice)
    }

    /// `agent.act` on this stack, handing the agent what it reads in this mode: the masks (RGBM
    /// input, or a `given` gate) and the clean counts (a `clean` gate).
    pub(super) fn act(&self, agent: &mut Agent, step: u64, eval_mode: bool) -> Result<Vec<f32>> {
        let source = agent.gate_source(eval_mode);
        let needs_masks = agent.config().method.components().mask_input || source == Some(GateSource::Given);
        let masks = needs_masks.then(|| self.mask_input());
        let clean = (source == Some(GateSource::Clean)).then_some(&self.clean_counts[..]);
        Ok(agent.act(&self.chw(), masks.as_deref(), clean, step, eval_mode)?)
    }

    /// The intrinsic reward of the transition that led to this stack's newest frame, computed
    /// at collection time by the methods that do so ([`Agent::collection_rewards`]).
    pub(super) fn collection_reward(&self, agent: &mut Agent, step: u64) -> Result<f32> {
        let masks = agent.config().method.uses_masks().then(|| self.mask_input());
        Ok(agent.collection_rewards(&self.chw(), masks.as_deref(), 1, step)?[0])
    }
}
