//! DrQ-v2's `FrameStack`: the agent sees the last `k` frames, and on reset the first frame fills
//! every slot (`drqv2:dmc.py` `FrameStackWrapper`).
//!
//! The replay buffer does not keep stacks (it stores each frame once and rebuilds stacks when it
//! samples, see [`ReplayBuffer`](crate::ReplayBuffer)); this type is what the acting side uses, and
//! the two agree frame for frame: [`stack_frame_indices`] is the rule both follow.

use std::collections::VecDeque;

use crate::image::Image;

/// The DrQ-v2 stack depth (`frame_stack: 3` in `cfgs/config.yaml`).
pub const DEFAULT_FRAME_STACK: usize = 3;

/// The last `k` items of an episode, oldest first, with the first item repeated after a reset.
///
/// Generic so the same rule serves frames (`FrameStack<Image>`) and the masks that go with them
/// (`FrameStack<Vec<Mask>>`).
///
/// ```
/// use cde_core::FrameStack;
///
/// let mut stack = FrameStack::new(3);
/// stack.reset('a');
/// assert_eq!(stack.iter().copied().collect::<String>(), "aaa");
/// stack.push('b');
/// stack.push('c');
/// stack.push('d');
/// assert_eq!(stack.iter().copied().collect::<String>(), "bcd");
/// ```
#[derive(Clone, Debug)]
pub struct FrameStack<T> {
    depth: usize,
    items: VecDeque<T>,
}

impl<T: Clone> FrameStack<T> {
    /// An empty stack of depth `depth`; call [`FrameStack::reset`] before reading it.
    ///
    /// # Panics
    /// If `depth` is 0 (a config error that [`RunConfig::validate`](crate::RunConfig::validate)
    /// reports before a stack is built).
    pub fn new(depth: usize) -> FrameStack<T> {
        assert!(depth > 0, "a frame stack needs depth >= 1");
        FrameStack { depth, items: VecDeque::with_capacity(depth) }
    }

    /// Starts an episode: every slot holds `first`, as DrQ-v2 does on `reset()`.
    pub fn reset(&mut self, first: T) {
        self.items.clear();
        for _ in 1..self.depth {
            self.items.push_back(first.clone());
        }
        self.items.push_back(first);
    }

    /// Adds the newest item, dropping the oldest.
    ///
    /// # Panics
    /// If the stack was never reset (pushing into an empty stack would silently build a stack
    /// with fewer than `depth` frames).
    pub fn push(&mut self, item: T) {
        assert!(!self.items.is_empty(), "FrameStack::push before FrameStack::reset");
        self.items.pop_front();
        self.items.push_back(item);
    }

    /// The stack depth `k`.
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// Whether [`FrameStack::reset`] has been called.
    pub fn is_ready(&self) -> bool {
        !self.items.is_empty()
    }

    /// The items, oldest first (empty before the first reset).
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &T> {
        self.items.iter()
    }

    /// The newest item.
    pub fn latest(&self) -> Option<&T> {
        self.items.back()
    }

}

impl FrameStack<Image> {
    /// The stacked frames as the encoder takes them: `[3k, H, W]` u8, oldest frame first, each
    /// frame channel-major (CHW), the same layout as [`Batch::obs`](crate::Batch::obs).
    ///
    /// # Panics
    /// Before the first reset.
    pub fn to_chw(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_chw(&mut out);
        out
    }

    /// Like [`FrameStack::to_chw`], appending to `out` so a caller can reuse one buffer.
    ///
    /// # Panics
    /// Before the first reset.
    pub fn write_chw(&self, out: &mut Vec<u8>) {
        assert!(self.is_ready(), "FrameStack::write_chw before FrameStack::reset");
        for frame in &self.items {
            let start = out.len();
            out.resize(start + frame.as_bytes().len(), 0);
            hwc_to_chw(frame, &mut out[start..]);
        }
    }
}

/// Which frames of an episode make up a stack of depth `depth` after frame `t` (frame 0 is the
/// reset frame), oldest first: `max(t + 1 - depth + i, 0)` for `i` in `0..depth`.
pub fn stack_frame_indices(depth: usize, t: usize) -> impl ExactSizeIterator<Item = usize> {
    (0..depth).map(move |i| (t + 1 + i).saturating_sub(depth))
}

/// Writes an HWC image channel-major into `out` (`out.len()` must equal the image's byte count).
pub fn hwc_to_chw(image: &Image, out: &mut [u8]) {
    let channels = image.channels() as usize;
    let plane = image.width() as usize * image.height() as usize;
    assert_eq!(out.len(), plane * channels, "hwc_to_chw output size");
    for (pixel_index, pixel) in image.as_bytes().chunks_exact(channels).enumerate() {
        for (channel, &value) in pixel.iter().enumerate() {
            out[channel * plane + pixel_index] = value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(value: u8) -> Image {
        let data = (0..2 * 2 * 3).map(|i| value.wrapping_add(i as u8)).collect();
        Image::from_raw(2, 2, 3, data).unwrap()
    }

    #[test]
    fn reset_repeats_the_first_frame() {
        let mut stack = FrameStack::new(3);
        stack.reset(frame(10));
        assert_eq!(stack.iter().len(), 3);
        assert!(stack.iter().all(|f| *f == frame(10)));
    }

    #[test]
    fn push_slides_the_window() {
        let mut stack = FrameStack::new(3);
        stack.reset(1);
        stack.push(2);
        assert_eq!(stack.iter().copied().collect::<Vec<_>>(), [1, 1, 2]);
        stack.push(3);
        stack.push(4);
        assert_eq!(stack.iter().copied().collect::<Vec<_>>(), [2, 3, 4]);
        assert_eq!(stack.latest(), Some(&4));
        stack.reset(9);
        assert_eq!(stack.iter().copied().collect::<Vec<_>>(), [9, 9, 9]);
    }

    #[test]
    fn frame_indices_match_what_the_stack_holds() {
        let mut stack = FrameStack::new(3);
        stack.reset(0usize);
        for t in 0..6 {
            if t > 0 {
                stack.push(t);
            }
            let held: Vec<usize> = stack.iter().copied().collect();
            let rule: Vec<usize> = stack_frame_indices(3, t).collect();
            assert_eq!(held, rule, "t = {t}");
        }
    }

    #[test]
    fn chw_layout_is_channel_major_oldest_first() {
        let mut stack = FrameStack::new(2);
        stack.reset(frame(0));
        stack.push(frame(100));
        let chw = stack.to_chw();
        assert_eq!(chw.len(), 2 * 3 * 4);
        // Frame 0, channel 0: pixels 0..4 have HWC offsets 0, 3, 6, 9.
        assert_eq!(&chw[0..4], &[0, 3, 6, 9]);
        // Frame 0, channel 2.
        assert_eq!(&chw[8..12], &[2, 5, 8, 11]);
        // Frame 1, channel 1.
        assert_eq!(&chw[16..20], &[101, 104, 107, 110]);
    }

    #[test]
    #[should_panic(expected = "before FrameStack::reset")]
    fn push_before_reset_panics() {
        FrameStack::new(3).push(1);
    }
}
