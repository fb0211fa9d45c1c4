//! The sampled minibatch and DrQ-v2's random shift, done as an integer crop on u8 data.

use std::fmt;

/// DrQ-v2's `RandomShiftsAug(pad=4)`: each side is replicate-padded by 4 pixels and an
/// `H x W` window is cut at an offset drawn from `0..=8` in x and y (drqv2 `drqv2.py`).
pub const RANDOM_SHIFT_PAD: usize = 4;

/// One sampled minibatch, all buffers row-major, ready to become tensors.
///
/// Sample `b` of the batch is the n-step transition DrQ-v2 samples (drqv2 `replay_buffer.py`): an
/// episode drawn uniformly, `idx` drawn uniformly in `1..=T - nstep + 1`, `obs` the frame stack
/// after step `idx - 1`, `action` the action of step `idx`, `next_obs` the stack after step
/// `idx + nstep - 1`.
#[derive(Clone, Default, PartialEq)]
pub struct Batch {
    /// `B`, samples in the batch.
    pub batch_size: usize,
    /// `K`, frames per stack (3).
    pub frame_stack: usize,
    /// `H` of each frame (the shift crops back to the stored size, 84).
    pub height: usize,
    /// `W` of each frame.
    pub width: usize,
    /// `C`, masks per frame (0 for the RGB baseline).
    pub num_concepts: usize,
    /// `A`, action components.
    pub action_dim: usize,
    /// `[B, 3K, H, W]`: stacked RGB frames, oldest first, CHW per frame; shifted if requested.
    pub obs: Vec<u8>,
    /// `[B, 3K, H, W]`: the stack `nstep` steps later, with its own, independent shift.
    pub next_obs: Vec<u8>,
    /// `[B, K, C, H, W]` of 0/1: the given mask of each stacked frame of `obs`, with the **same**
    /// shift as that sample's `obs`.
    pub obs_masks: Vec<u8>,
    /// `[B, K, C, H, W]` of 0/1, with the same shift as that sample's `next_obs`.
    pub next_obs_masks: Vec<u8>,
    /// `[B, C]`: the pixel count of each concept's clean (ground-truth) mask in the newest frame
    /// of `obs`, counted on the unshifted frame: what the visibility gate counts with
    /// `gate_source = clean`.
    pub obs_clean_counts: Vec<u32>,
    /// `[B, C]`: the same for the newest frame of `next_obs`.
    pub next_obs_clean_counts: Vec<u32>,
    /// `[B, C]`: the pixel count of each concept's **given** mask in the newest frame of `obs`,
    /// counted on the unshifted frame (not on `obs_masks`, whose crop may push pixels out): what
    /// the visibility gate counts with `gate_source = given`, as acting counts it.
    pub obs_given_counts: Vec<u32>,
    /// `[B, C]`: the same for the newest frame of `next_obs`.
    pub next_obs_given_counts: Vec<u32>,
    /// `[B, A]`: the action taken at `obs`.
    pub action: Vec<f32>,
    /// `[B]`: `sum_{i<n} (prod_{k<i} gamma * d[idx+k]) * r[idx+i]`, DrQ-v2's n-step reward of the
    /// env's rewards.
    pub reward: Vec<f32>,
    /// `[B]`: the same n-step sum of the intrinsic rewards stored at collection time (paper,
    /// Algorithm 1). The TD target's reward is `reward + intrinsic_reward`, i.e. the n-step sum of
    /// `r_env + r_int`.
    pub intrinsic_reward: Vec<f32>,
    /// `[B]`: `prod_{i<n} gamma * d[idx+i]`; 0 when the window reaches a true terminal.
    pub discount: Vec<f32>,
    /// `[B, 3]`: end-effector position (m) at `obs`.
    pub ee_pos: Vec<f32>,
}

impl fmt::Debug for Batch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "Batch(B={}, K={}, {}x{}, C={}, A={})",
            self.batch_size, self.frame_stack, self.height, self.width, self.num_concepts, self.action_dim
        )
    }
}

impl Batch {
    /// Shape of `obs` and `next_obs`: `[B, 3K, H, W]`.
    pub fn obs_shape(&self) -> [usize; 4] {
        [self.batch_size, 3 * self.frame_stack, self.height, self.width]
    }

    /// Shape of `obs_masks` and `next_obs_masks`: `[B, K, C, H, W]`.
    pub fn masks_shape(&self) -> [usize; 5] {
        [self.batch_size, self.frame_stack, self.num_concepts, self.height, self.width]
    }

    /// `[B, C, H, W]`: the masks of the newest frame of `obs` (the frame the concept head
    /// reconstructs).
    pub fn last_obs_masks(&self) -> Vec<u8> {
        self.newest_frame_masks(&self.obs_masks)
    }

    /// `[B, C, H, W]`: the masks of the newest frame of `next_obs`.
    pub fn last_next_obs_masks(&self) -> Vec<u8> {
        self.newest_frame_masks(&self.next_obs_masks)
    }

    /// A batch of random data at the paper's sizes (`B x 9 x 84 x 84` frames, one concept whose
    /// masks are ~10% on, four action components, n-step rewards in `0..3`, discount 0.99^3), the
    /// same for a seed: what the update benchmarks (criterion's `update` and `xtask bench`) time.
    /// An update's cost does not depend on the values, only on the sizes.
    pub fn random(batch_size: usize, seed: u64) -> Batch {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (frame_stack, side, num_concepts, action_dim) = (3, 84, 1, 4);
        let frames = batch_size * 3 * frame_stack * side * side;
        let masks = batch_size * frame_stack * num_concepts * side * side;
        Batch {
            batch_size,
            frame_stack,
            height: side,
            width: side,
            num_concepts,
            action_dim,
            obs: (0..frames).map(|_| rng.random()).collect(),
            next_obs: (0..frames).map(|_| rng.random()).collect(),
            obs_masks: (0..masks).map(|_| u8::from(rng.random_bool(0.1))).collect(),
            next_obs_masks: (0..masks).map(|_| u8::from(rng.random_bool(0.1))).collect(),
            action: (0..batch_size * action_dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
            reward: (0..batch_size).map(|_| rng.random_range(0.0..3.0)).collect(),
            discount: vec![0.99f32.powi(3); batch_size],
            ee_pos: vec![0.0; batch_size * 3],
            ..Batch::default()
        }
        .with_unshifted_counts()
    }

    /// For a batch built by hand (tests, benchmarks), whose masks are not shifted: sets
    /// `obs_given_counts` and `next_obs_given_counts` to the pixel counts of the newest frame's
    /// masks, and `intrinsic_reward` to zeros if it is empty. [`crate::ReplayBuffer::sample`]
    /// fills all three itself.
    pub fn with_unshifted_counts(mut self) -> Batch {
        let count = |batch: &Batch, masks: Vec<u8>| -> Vec<u32> {
            let plane = batch.height * batch.width;
            masks.chunks_exact(plane.max(1)).map(|m| m.iter().filter(|&&v| v != 0).count() as u32).collect()
        };
        self.obs_given_counts = count(&self, self.last_obs_masks());
        self.next_obs_given_counts = count(&self, self.last_next_obs_masks());
        if self.intrinsic_reward.is_empty() {
            self.intrinsic_reward = vec![0.0; self.batch_size];
        }
        self
    }

    fn newest_frame_masks(&self, masks: &[u8]) -> Vec<u8> {
        let per_frame = self.num_concepts * self.height * self.width;
        let per_sample = self.frame_stack * per_frame;
        let newest = (self.frame_stack.max(1) - 1) * per_frame;
        let mut out = Vec::with_capacity(self.batch_size * per_frame);
        for sample in masks.chunks_exact(per_sample.max(1)).take(self.batch_size) {
            out.extend_from_slice(&sample[newest..newest + per_frame]);
        }
        out
    }

    /// Sets the shape and sizes every buffer for it; contents are then overwritten by sampling.
    pub(crate) fn reshape(
        &mut self,
        batch_size: usize,
        frame_stack: usize,
        height: usize,
        width: usize,
        num_concepts: usize,
        action_dim: usize,
    ) {
        self.batch_size = batch_size;
        self.frame_stack = frame_stack;
        self.height = height;
        self.width = width;
        self.num_concepts = num_concepts;
        self.action_dim = action_dim;
        let frames = batch_size * 3 * frame_stack * height * width;
        let masks = batch_size * frame_stack * num_concepts * height * width;
        self.obs.resize(frames, 0);
        self.next_obs.resize(frames, 0);
        self.obs_masks.resize(masks, 0);
        self.next_obs_masks.resize(masks, 0);
        self.obs_clean_counts.resize(batch_size * num_concepts, 0);
        self.next_obs_clean_counts.resize(batch_size * num_concepts, 0);
        self.obs_given_counts.resize(batch_size * num_concepts, 0);
        self.next_obs_given_counts.resize(batch_size * num_concepts, 0);
        self.action.resize(batch_size * action_dim, 0.0);
        self.reward.resize(batch_size, 0.0);
        self.intrinsic_reward.resize(batch_size, 0.0);
        self.discount.resize(batch_size, 0.0);
        self.ee_pos.resize(batch_size * 3, 0.0);
    }
}

/// A random-shift offset, as DrQ-v2 draws it: `(sx, sy)` each in `0..=2 * pad`. The window starts
/// at `(sx, sy)` of the padded image, so `(pad, pad)` is the identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shift {
    /// Horizontal offset into the padded image, `0..=2 * RANDOM_SHIFT_PAD`.
    pub sx: usize,
    /// Vertical offset into the padded image, `0..=2 * RANDOM_SHIFT_PAD`.
    pub sy: usize,
}

impl Shift {
    /// No shift: the window sits exactly on the original image.
    pub const IDENTITY: Shift = Shift { sx: RANDOM_SHIFT_PAD, sy: RANDOM_SHIFT_PAD };

    fn offsets(self) -> (isize, isize) {
        (self.sx as isize - RANDOM_SHIFT_PAD as isize, self.sy as isize - RANDOM_SHIFT_PAD as isize)
    }
}

/// `dst.fill(value)` for the few border pixels of a shift (at most [`RANDOM_SHIFT_PAD`]) with
/// fixed-size stores: a `fill` of a run-time length becomes a `memset` call, and one call per row
/// made up a fifth of the sampling time.
#[inline(always)]
fn fill_border(dst: &mut [u8], value: u8) {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match dst.len() {
                0 => {}
                $($n => *<&mut [u8; $n]>::try_from(dst).expect("length checked") = [value; $n],)*
                _ => dst.fill(value),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8);
}

/// Shifts one row: `out[j] = row[clamp(j + dx, 0, W - 1)]`.
#[inline]
fn shift_row(row: &[u8], dx: isize, out: &mut [u8]) {
    let width = row.len();
    if dx >= 0 {
        let dx = (dx as usize).min(width - 1);
        out[..width - dx].copy_from_slice(&row[dx..]);
        fill_border(&mut out[width - dx..], row[width - 1]);
    } else {
        let dx = ((-dx) as usize).min(width - 1);
        fill_border(&mut out[..dx], row[0]);
        out[dx..].copy_from_slice(&row[..width - dx]);
    }
}

/// [`shift_row`] for `n` consecutive rows at once: the shifted rows of a contiguous block are one
/// contiguous run of the source, so the block is copied with a single `memcpy` (two for the row
/// at the end that would read past the block), then the `|dx|` edge pixels of each row are
/// patched with that row's replicated border pixel.
fn shift_rows(rows: &[u8], width: usize, dx: isize, out: &mut [u8]) {
    let n = rows.len() / width;
    if n == 0 {
        return;
    }
    let d = dx.unsigned_abs().min(width - 1);
    if d == 0 {
        out.copy_from_slice(rows);
    } else if dx > 0 {
        // out[i][j] = rows[i][j + d] for j < width - d: out[k] = rows[k + d] across rows.
        let last = (n - 1) * width;
        out[..last].copy_from_slice(&rows[d..last + d]);
        out[last..last + width - d].copy_from_slice(&rows[last + d..]);
        for (out_row, row) in out.chunks_exact_mut(width).zip(rows.chunks_exact(width)) {
            fill_border(&mut out_row[width - d..], row[width - 1]);
        }
    } else {
        // out[i][j] = rows[i][j - d] for j >= d: out[k] = rows[k - d] across rows.
        out[width..].copy_from_slice(&rows[width - d..rows.len() - d]);
        out[d..width].copy_from_slice(&rows[..width - d]);
        for (out_row, row) in out.chunks_exact_mut(width).zip(rows.chunks_exact(width)) {
            fill_border(&mut out_row[..d], row[0]);
        }
    }
}

/// Random shift of one `H x W` plane: `out[i][j] = padded[i + sy][j + sx]`, where `padded` is
/// `plane` replicate-padded by [`RANDOM_SHIFT_PAD`] on every side. Equivalently,
/// `out[i][j] = plane[clamp(i + sy - pad)][clamp(j + sx - pad)]`, which is what is computed: the
/// rows whose source row needs no clamping as one block, the few clamped border rows one by one.
pub fn shift_plane(plane: &[u8], height: usize, width: usize, shift: Shift, out: &mut [u8]) {
    assert_eq!(plane.len(), height * width, "shift_plane input size");
    assert_eq!(out.len(), height * width, "shift_plane output size");
    if shift == Shift::IDENTITY {
        out.copy_from_slice(plane);
        return;
    }
    let (dx, dy) = shift.offsets();
    // Output rows first..end read source rows first + dy..end + dy, all inside the plane.
    let first = (-dy).clamp(0, height as isize) as usize;
    let end = (height as isize - dy).clamp(first as isize, height as isize) as usize;
    if first < end {
        let source_first = (first as isize + dy) as usize;
        let source_end = (end as isize + dy) as usize;
        shift_rows(
            &plane[source_first * width..source_end * width],
            width,
            dx,
            &mut out[first * width..end * width],
        );
    }
    let top_row = &plane[..width];
    for out_row in out[..first * width].chunks_exact_mut(width) {
        shift_row(top_row, dx, out_row);
    }
    let bottom_row = &plane[(height - 1) * width..];
    for out_row in out[end * width..].chunks_exact_mut(width) {
        shift_row(bottom_row, dx, out_row);
    }
}

/// Unpacks a mask stored as byte-aligned packed rows (`row_bytes` per row) into one 0/1 byte per
/// pixel. `out` is `height * width + 8` long: each row is unpacked 8 pixels at a time and may
/// spill up to 7 bytes into the next row, which the next row then overwrites.
pub(crate) fn unpack_mask(packed: &[u8], height: usize, width: usize, row_bytes: usize, out: &mut [u8]) {
    debug_assert_eq!(packed.len(), height * row_bytes);
    debug_assert!(out.len() >= height * width + 8);
    for (y, row) in packed.chunks_exact(row_bytes).enumerate() {
        let start = y * width;
        super::episode::unpack_row(row, &mut out[start..start + 8 * row_bytes]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition: replicate-pad, then cut the window at (sx, sy).
    fn padded_crop(plane: &[u8], height: usize, width: usize, shift: Shift) -> Vec<u8> {
        let pad = RANDOM_SHIFT_PAD;
        let (ph, pw) = (height + 2 * pad, width + 2 * pad);
        let mut padded = vec![0u8; ph * pw];
        for y in 0..ph {
            for x in 0..pw {
                let sy = y.saturating_sub(pad).min(height - 1);
                let sx = x.saturating_sub(pad).min(width - 1);
                padded[y * pw + x] = plane[sy * width + sx];
            }
        }
        let mut out = Vec::with_capacity(height * width);
        for i in 0..height {
            for j in 0..width {
                out.push(padded[(i + shift.sy) * pw + j + shift.sx]);
            }
        }
        out
    }

    /// `Batch::random` is what the update benchmarks time: the paper's shapes, consistent buffer
    /// lengths and counts, and the same batch for a seed.
    #[test]
    fn random_batches_have_the_paper_shapes_and_repeat_for_a_seed() {
        let batch = Batch::random(4, 7);
        assert_eq!(batch.obs_shape(), [4, 9, 84, 84]);
        assert_eq!(batch.obs.len(), 4 * 9 * 84 * 84);
        assert_eq!(batch.obs_masks.len(), 4 * 3 * 84 * 84);
        assert_eq!((batch.action.len(), batch.reward.len(), batch.intrinsic_reward.len()), (16, 4, 4));
        let on: u32 = batch.obs_given_counts.iter().sum();
        assert!((2000..3700).contains(&on), "about 10% of 4 x 7056 mask pixels on, got {on}");
        assert_eq!(batch, Batch::random(4, 7));
        assert_ne!(batch.obs, Batch::random(4, 8).obs);
    }

    #[test]
    fn every_shift_equals_the_padded_crop() {
        let (height, width) = (11, 13);
        let plane: Vec<u8> = (0..height * width).map(|i| (i * 7 % 251) as u8).collect();
        for sy in 0..=2 * RANDOM_SHIFT_PAD {
            for sx in 0..=2 * RANDOM_SHIFT_PAD {
                let shift = Shift { sx, sy };
                let mut out = vec![0u8; height * width];
                shift_plane(&plane, height, width, shift, &mut out);
                assert_eq!(out, padded_crop(&plane, height, width, shift), "{shift:?}");
            }
        }
    }

    #[test]
    fn unpacking_a_whole_mask_matches_the_mask() {
        let (height, width) = (7, 13);
        let mask = crate::Mask::from_fn(width as u32, height as u32, |x, y| (x * 3 + y * 5) % 7 < 3);
        let mut packed = Vec::new();
        super::super::episode::pack_mask_rows(&mask, &mut packed);
        let mut out = vec![9u8; height * width + 8];
        unpack_mask(&packed, height, width, width.div_ceil(8), &mut out);
        assert_eq!(out[..height * width], mask.to_bytes()[..]);
    }

    proptest::proptest! {
        #[test]
        fn zero_shift_is_identity(
            height in 1usize..20, width in 1usize..20, seed in proptest::num::u8::ANY
        ) {
            let plane: Vec<u8> = (0..height * width).map(|i| (i as u8).wrapping_mul(31) ^ seed).collect();
            let mut out = vec![0u8; height * width];
            shift_plane(&plane, height, width, Shift::IDENTITY, &mut out);
            proptest::prop_assert_eq!(&out, &plane);
            // The row-wise path must agree with the identity shortcut.
            let mut rowwise = vec![0u8; height * width];
            for (i, row) in rowwise.chunks_exact_mut(width).enumerate() {
                shift_row(&plane[i * width..(i + 1) * width], 0, row);
            }
            proptest::prop_assert_eq!(&rowwise, &plane);
        }

        #[test]
        fn shifts_of_tiny_planes_match_the_definition(
            height in 1usize..6, width in 1usize..6, sx in 0usize..=8, sy in 0usize..=8
        ) {
            let plane: Vec<u8> = (0..height * width).map(|i| i as u8).collect();
            let shift = Shift { sx, sy };
            let mut out = vec![0u8; height * width];
            shift_plane(&plane, height, width, shift, &mut out);
            proptest::prop_assert_eq!(out, padded_crop(&plane, height, width, shift));
        }
    }
}
