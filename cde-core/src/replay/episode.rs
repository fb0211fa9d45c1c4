//! One episode as the buffer keeps it: every frame once (CHW u8), every given mask bit-packed by
//! rows, the clean (ground-truth) pixel count of every concept, and DrQ-v2's per-step action,
//! extrinsic and intrinsic reward and discount, with step 0 the reset step.

use crate::frame_stack::hwc_to_chw;
use crate::image::Image;
use crate::mask::Mask;

use super::{ReplayError, ReplaySpec};

/// Colour channels of a stored frame (RGB).
pub(crate) const RGB_CHANNELS: usize = 3;

/// What the buffer keeps of one observation: the frame, the masks the agent was **given** (from
/// its [`MaskSource`](crate::MaskSource), possibly noisy: not the ground truth), the pixel count
/// of each concept's **clean** (ground-truth) mask, and the end-effector position.
///
/// The clean counts are all a visibility gate `p = 1[count >= eps]` needs, so the agent can gate
/// on the ground truth (`gate_source = clean`) while learning from noisy masks, without a second
/// mask per frame in the buffer.
#[derive(Clone, Copy, Debug)]
pub struct FrameRecord<'a> {
    /// The RGB frame, `height x width x 3`.
    pub rgb: &'a Image,
    /// One given mask per concept, each `height x width`; empty for the RGB baseline.
    pub masks: &'a [Mask],
    /// The pixel count of each concept's ground-truth mask, one per entry of `masks`. `None`: the
    /// given masks are the ground truth, and their own counts are stored.
    pub clean_counts: Option<&'a [u32]>,
    /// End-effector position in world coordinates (m). Stored as given, even if non-finite after
    /// a physics blow-up: it is logged, never learned from.
    pub ee_pos: [f32; 3],
}

impl<'a> FrameRecord<'a> {
    /// Bundles the parts of an observation the buffer stores. The given masks are taken as the
    /// ground truth too; call [`FrameRecord::with_clean_counts`] when they are degraded.
    pub fn new(rgb: &'a Image, masks: &'a [Mask], ee_pos: [f32; 3]) -> FrameRecord<'a> {
        FrameRecord { rgb, masks, clean_counts: None, ee_pos }
    }

    /// The same record with the ground-truth pixel count of each concept (`Mask::count` of the
    /// env's masks), for when `masks` come from a noisy or learned source.
    pub fn with_clean_counts(self, clean_counts: &'a [u32]) -> FrameRecord<'a> {
        FrameRecord { clean_counts: Some(clean_counts), ..self }
    }
}

/// Per-episode columns, shared by the builder and the stored episode. Row `t` is stored step `t`;
/// step 0 is the reset (zero action, reward 0, discount 1).
#[derive(Clone, Debug, PartialEq, Default)]
pub(crate) struct Columns {
    /// `[steps + 1, 3, H, W]`.
    pub frames: Vec<u8>,
    /// `[steps + 1, C, H, row_bytes]`: bit `x % 8` of byte `x / 8` of a row is pixel `x`.
    pub masks: Vec<u8>,
    /// `[steps + 1, C]`: pixels of each concept's ground-truth mask.
    pub clean_counts: Vec<u32>,
    /// `[steps + 1, 3]`.
    pub ee_pos: Vec<f32>,
    /// `[steps + 1, A]`; row 0 is zeros.
    pub actions: Vec<f32>,
    /// `[steps + 1]`: the env's reward r_env; entry 0 is 0.
    pub rewards: Vec<f32>,
    /// `[steps + 1]`: the intrinsic reward r_int computed when the step was collected (paper,
    /// Algorithm 1); 0 where no method rewards at collection time. Entry 0 is 0.
    pub intrinsic_rewards: Vec<f32>,
    /// `[steps + 1]`: 0 on a true terminal, 1 otherwise (entry 0 is 1).
    pub discounts: Vec<f32>,
}

impl Columns {
    fn shrink_to_fit(&mut self) {
        self.frames.shrink_to_fit();
        self.masks.shrink_to_fit();
        self.clean_counts.shrink_to_fit();
        self.ee_pos.shrink_to_fit();
        self.actions.shrink_to_fit();
        self.rewards.shrink_to_fit();
        self.intrinsic_rewards.shrink_to_fit();
        self.discounts.shrink_to_fit();
    }

    pub fn heap_bytes(&self) -> usize {
        self.frames.capacity()
            + self.masks.capacity()
            + 4 * (self.clean_counts.capacity()
                + self.ee_pos.capacity()
                + self.actions.capacity()
                + self.rewards.capacity()
                + self.intrinsic_rewards.capacity()
                + self.discounts.capacity())
    }
}

/// Packs a mask row by row, each row padded to whole bytes so that unpacking a row is a table
/// lookup per byte (an 84-wide row takes 11 bytes).
pub(crate) fn pack_mask_rows(mask: &Mask, out: &mut Vec<u8>) {
    let width = mask.width() as usize;
    let words = mask.words();
    let row_bytes = width.div_ceil(8);
    for y in 0..mask.height() as usize {
        let start = out.len();
        out.resize(start + row_bytes, 0);
        let row = &mut out[start..];
        for x in 0..width {
            let bit = y * width + x;
            if (words[bit / 64] >> (bit % 64)) & 1 == 1 {
                row[x / 8] |= 1 << (x % 8);
            }
        }
    }
}

/// One byte of a packed row to eight 0/1 bytes, little-endian (`LUT[b].to_le_bytes()[k]` is bit k).
pub(crate) static UNPACK_LUT: [u64; 256] = {
    let mut table = [0u64; 256];
    let mut byte = 0;
    while byte < 256 {
        let mut bits = 0u64;
        let mut k = 0;
        while k < 8 {
            bits |= (((byte >> k) & 1) as u64) << (8 * k);
            k += 1;
        }
        table[byte] = bits;
        byte += 1;
    }
    table
};

/// Unpacks one packed row into `out` (`out.len()` is `8 * row.len()`; bytes past the width are 0).
#[inline]
pub(crate) fn unpack_row(row: &[u8], out: &mut [u8]) {
    for (chunk, &byte) in out.chunks_exact_mut(8).zip(row) {
        chunk.copy_from_slice(&UNPACK_LUT[byte as usize].to_le_bytes());
    }
}

/// An episode being collected. Build it with [`ReplayBuffer::start_episode`] (or
/// [`EpisodeBuilder::new`]), [`push`](EpisodeBuilder::push) every step, then hand it to
/// [`ReplayBuffer::finish_episode`], which stores it and writes its file. Independent of the
/// buffer, so a vector env can fill one builder per env.
///
/// [`ReplayBuffer::start_episode`]: super::ReplayBuffer::start_episode
/// [`ReplayBuffer::finish_episode`]: super::ReplayBuffer::finish_episode
#[derive(Clone, Debug)]
pub struct EpisodeBuilder {
    pub(crate) spec: ReplaySpec,
    pub(crate) columns: Columns,
    pub(crate) num_steps: usize,
    pub(crate) terminated: bool,
}

impl EpisodeBuilder {
    /// Starts an episode from its reset observation (stored as step 0, DrQ-v2's dummy step).
    pub fn new(spec: &ReplaySpec, first: FrameRecord<'_>) -> Result<EpisodeBuilder, ReplayError> {
        spec.validate()?;
        let mut builder = EpisodeBuilder {
            spec: spec.clone(),
            columns: Columns::default(),
            num_steps: 0,
            terminated: false,
        };
        builder.append_frame(first)?;
        builder.columns.actions.resize(spec.action_dim, 0.0);
        builder.columns.rewards.push(0.0);
        builder.columns.intrinsic_rewards.push(0.0);
        builder.columns.discounts.push(1.0);
        Ok(builder)
    }

    /// Records one env step: the `action` taken, the `reward` received, whether the env reported
    /// a true terminal (`terminated`, stored as discount 0; a time-limit truncation is not a
    /// terminal and keeps discount 1), and the observation that followed. No intrinsic reward
    /// (0); see [`EpisodeBuilder::push_with_intrinsic`].
    ///
    /// Nothing is appended when an error is returned.
    pub fn push(
        &mut self,
        action: &[f32],
        reward: f32,
        terminated: bool,
        next: FrameRecord<'_>,
    ) -> Result<(), ReplayError> {
        self.push_with_intrinsic(action, reward, 0.0, terminated, next)
    }

    /// [`EpisodeBuilder::push`] with the step's intrinsic reward, computed at collection time
    /// from `next` (paper, Algorithm 1: `r_int_t` from `o_{t+1}`). It is stored beside the env's
    /// reward, and the n-step return sums both.
    ///
    /// Nothing is appended when an error is returned.
    pub fn push_with_intrinsic(
        &mut self,
        action: &[f32],
        reward: f32,
        intrinsic_reward: f32,
        terminated: bool,
        next: FrameRecord<'_>,
    ) -> Result<(), ReplayError> {
        if self.terminated {
            return Err(ReplayError::PushAfterTerminal { steps: self.num_steps });
        }
        if action.len() != self.spec.action_dim {
            return Err(ReplayError::ActionLength { expected: self.spec.action_dim, got: action.len() });
        }
        if let Some(index) = action.iter().position(|v| !v.is_finite()) {
            return Err(ReplayError::NonFinite { what: "action", index, value: action[index] });
        }
        if !reward.is_finite() {
            return Err(ReplayError::NonFinite { what: "reward", index: 0, value: reward });
        }
        if !intrinsic_reward.is_finite() {
            return Err(ReplayError::NonFinite { what: "intrinsic reward", index: 0, value: intrinsic_reward });
        }
        self.append_frame(next)?;
        self.columns.actions.extend_from_slice(action);
        self.columns.rewards.push(reward);
        self.columns.intrinsic_rewards.push(intrinsic_reward);
        self.columns.discounts.push(if terminated { 0.0 } else { 1.0 });
        self.num_steps += 1;
        self.terminated = terminated;
        Ok(())
    }

    /// Env steps recorded so far (the reset observation is not a step).
    pub fn num_steps(&self) -> usize {
        self.num_steps
    }

    /// Whether the last step was a true terminal (no further step may be pushed).
    pub fn is_terminated(&self) -> bool {
        self.terminated
    }

    /// Checks the frame and masks against the spec, then appends them (all or nothing).
    fn append_frame(&mut self, frame: FrameRecord<'_>) -> Result<(), ReplayError> {
        let spec = &self.spec;
        let rgb = frame.rgb;
        if (rgb.width(), rgb.height(), rgb.channels() as usize)
            != (spec.width, spec.height, RGB_CHANNELS)
        {
            return Err(ReplayError::FrameSize {
                what: "rgb frame",
                expected: format!("{}x{}x{RGB_CHANNELS}", spec.width, spec.height),
                got: format!("{}x{}x{}", rgb.width(), rgb.height(), rgb.channels()),
            });
        }
        if frame.masks.len() != spec.num_concepts {
            return Err(ReplayError::MaskCount { expected: spec.num_concepts, got: frame.masks.len() });
        }
        for mask in frame.masks {
            if (mask.width(), mask.height()) != (spec.width, spec.height) {
                return Err(ReplayError::FrameSize {
                    what: "mask",
                    expected: format!("{}x{}", spec.width, spec.height),
                    got: format!("{}x{}", mask.width(), mask.height()),
                });
            }
        }
        if let Some(counts) = frame.clean_counts {
            if counts.len() != spec.num_concepts {
                return Err(ReplayError::CleanCountLength { expected: spec.num_concepts, got: counts.len() });
            }
            let pixels = spec.plane_len();
            if let Some(concept) = counts.iter().position(|&count| count as usize > pixels) {
                return Err(ReplayError::CleanCountTooLarge { concept, count: counts[concept], pixels });
            }
        }
        let columns = &mut self.columns;
        let start = columns.frames.len();
        columns.frames.resize(start + spec.frame_bytes(), 0);
        hwc_to_chw(rgb, &mut columns.frames[start..]);
        for mask in frame.masks {
            pack_mask_rows(mask, &mut columns.masks);
        }
        match frame.clean_counts {
            Some(counts) => columns.clean_counts.extend_from_slice(counts),
            None => columns.clean_counts.extend(frame.masks.iter().map(Mask::count)),
        }
        columns.ee_pos.extend_from_slice(&frame.ee_pos);
        Ok(())
    }

    pub(crate) fn into_stored(mut self, index: u64) -> StoredEpisode {
        self.columns.shrink_to_fit();
        StoredEpisode {
            index,
            num_steps: self.num_steps,
            terminated: self.terminated,
            spec: self.spec,
            columns: self.columns,
        }
    }
}

/// A finished episode in the buffer. Read-only; indices `t` run over stored steps `0..=num_steps`
/// where step 0 is the reset observation.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredEpisode {
    pub(crate) index: u64,
    pub(crate) num_steps: usize,
    pub(crate) terminated: bool,
    pub(crate) spec: ReplaySpec,
    pub(crate) columns: Columns,
}

impl StoredEpisode {
    /// The episode's number in this run (its file is `episode_{index:06}_{num_steps}.bin`).
    pub fn index(&self) -> u64 {
        self.index
    }

    /// Env steps (transitions) in the episode; it holds `num_steps + 1` frames.
    pub fn num_steps(&self) -> usize {
        self.num_steps
    }

    /// Whether it ended on a true terminal (rather than a truncation).
    pub fn is_terminated(&self) -> bool {
        self.terminated
    }

    /// Frame `t` as `[3, H, W]` u8.
    pub fn frame_chw(&self, t: usize) -> &[u8] {
        let size = self.spec.frame_bytes();
        &self.columns.frames[t * size..(t + 1) * size]
    }

    /// Frame `t` as an HWC [`Image`].
    pub fn frame(&self, t: usize) -> Image {
        let chw = self.frame_chw(t);
        let plane = self.spec.plane_len();
        let mut hwc = vec![0u8; chw.len()];
        for (pixel, out) in hwc.chunks_exact_mut(RGB_CHANNELS).enumerate() {
            for (channel, value) in out.iter_mut().enumerate() {
                *value = chw[channel * plane + pixel];
            }
        }
        Image::from_raw(self.spec.width, self.spec.height, RGB_CHANNELS as u32, hwc)
            .expect("a stored frame has the spec's size")
    }

    /// The given mask of concept `concept` at step `t`.
    pub fn mask(&self, t: usize, concept: usize) -> Mask {
        assert!(concept < self.spec.num_concepts, "concept {concept} out of range");
        let (width, height) = (self.spec.width as usize, self.spec.height as usize);
        let packed = self.spec.packed_mask_bytes();
        let start = (t * self.spec.num_concepts + concept) * packed;
        let rows = &self.columns.masks[start..start + packed];
        let row_bytes = self.spec.mask_row_bytes();
        let mut unpacked = vec![0u8; row_bytes * 8];
        let mut bytes = Vec::with_capacity(width * height);
        for row in rows.chunks_exact(row_bytes) {
            unpack_row(row, &mut unpacked);
            bytes.extend_from_slice(&unpacked[..width]);
        }
        Mask::from_bytes(self.spec.width, self.spec.height, &bytes)
            .expect("a stored mask has the spec's size")
    }

    /// The pixel count of each concept's clean (ground-truth) mask at step `t`, `[C]`.
    pub fn clean_counts(&self, t: usize) -> &[u32] {
        let concepts = self.spec.num_concepts;
        &self.columns.clean_counts[t * concepts..(t + 1) * concepts]
    }

    /// The action of step `t` (zeros for `t = 0`).
    pub fn action(&self, t: usize) -> &[f32] {
        let dim = self.spec.action_dim;
        &self.columns.actions[t * dim..(t + 1) * dim]
    }

    /// The env's reward of step `t` (0 for `t = 0`).
    pub fn reward(&self, t: usize) -> f32 {
        self.columns.rewards[t]
    }

    /// The intrinsic reward stored with step `t` at collection time (0 for `t = 0`, and where
    /// no method rewarded at collection).
    pub fn intrinsic_reward(&self, t: usize) -> f32 {
        self.columns.intrinsic_rewards[t]
    }

    /// The pixel count of each concept's given mask at step `t`, `[C]`, on the stored (unshifted)
    /// frame: what a `given` visibility gate counts.
    pub fn given_counts(&self, t: usize) -> impl Iterator<Item = u32> + '_ {
        let packed = self.spec.packed_mask_bytes();
        let concepts = self.spec.num_concepts;
        let frame = &self.columns.masks[t * concepts * packed..(t + 1) * concepts * packed];
        // Rows are padded with zero bits, so the popcount of the packed bytes is the pixel count.
        frame.chunks_exact(packed).map(|mask| mask.iter().map(|byte| byte.count_ones()).sum())
    }

    /// The per-step discount of step `t`: 0 after a true terminal, else 1.
    pub fn discount(&self, t: usize) -> f32 {
        self.columns.discounts[t]
    }

    /// The end-effector position at step `t`.
    pub fn ee_pos(&self, t: usize) -> [f32; 3] {
        let p = &self.columns.ee_pos[3 * t..3 * t + 3];
        [p[0], p[1], p[2]]
    }

    /// Heap bytes held by this episode.
    pub fn heap_bytes(&self) -> usize {
        self.columns.heap_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpack_table_matches_bit_extraction() {
        for byte in 0..=255u8 {
            let bytes = UNPACK_LUT[byte as usize].to_le_bytes();
            for (k, &value) in bytes.iter().enumerate() {
                assert_eq!(value, (byte >> k) & 1);
            }
        }
    }

    #[test]
    fn packed_rows_are_byte_aligned() {
        // 10 wide: 2 bytes per row; pixel (9, 1) is bit 1 of byte 3.
        let mask = Mask::from_fn(10, 2, |x, y| (x, y) == (9, 1) || (x, y) == (0, 0));
        let mut packed = Vec::new();
        pack_mask_rows(&mask, &mut packed);
        assert_eq!(packed, [0b1, 0, 0, 0b10]);
    }
}
