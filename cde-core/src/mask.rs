//! `Mask`: a binary segmentation, bit-packed so a replay buffer of 3e5 frames stays small.

use std::path::Path;

use crate::error::{Error, Result};
use crate::image::Image;

const WORD_BITS: usize = 64;

/// A binary `height x width` mask, bit `i` is pixel `(x = i % width, y = i / width)`, row 0 = top.
///
/// Storage is `ceil(width * height / 64)` words; an 84x84 mask takes 888 bytes instead of 7056.
/// Bits past `width * height` in the last word are always zero, so equality and counts are exact.
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct Mask {
    width: u32,
    height: u32,
    words: Vec<u64>,
}

impl std::fmt::Debug for Mask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Mask({}x{}, {} px set)", self.width, self.height, self.count())
    }
}

fn words_for(width: u32, height: u32) -> usize {
    (width as usize * height as usize).div_ceil(WORD_BITS)
}

impl Mask {
    /// An empty mask (no pixel set).
    pub fn new(width: u32, height: u32) -> Mask {
        Mask { width, height, words: vec![0; words_for(width, height)] }
    }

    /// A mask whose pixel `(x, y)` is `f(x, y)`.
    pub fn from_fn(width: u32, height: u32, mut f: impl FnMut(u32, u32) -> bool) -> Mask {
        let mut mask = Mask::new(width, height);
        for y in 0..height {
            for x in 0..width {
                if f(x, y) {
                    mask.set(x, y, true);
                }
            }
        }
        mask
    }

    /// Packs one byte per pixel (row-major, nonzero = set).
    pub fn from_bytes(width: u32, height: u32, bytes: &[u8]) -> Result<Mask> {
        let expected = width as usize * height as usize;
        if bytes.len() != expected {
            return Err(Error::BufferSize {
                what: "mask",
                width,
                height,
                channels: 1,
                expected,
                got: bytes.len(),
            });
        }
        let mut words = vec![0u64; words_for(width, height)];
        for (i, &byte) in bytes.iter().enumerate() {
            words[i / WORD_BITS] |= u64::from(byte != 0) << (i % WORD_BITS);
        }
        Ok(Mask { width, height, words })
    }

    /// Unpacks to one byte per pixel, 0 or 1, row-major.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(self.len());
        self.write_bytes(&mut bytes);
        bytes
    }

    /// Appends one byte per pixel (0 or 1) to `out`; lets callers unpack into a shared buffer.
    pub fn write_bytes(&self, out: &mut Vec<u8>) {
        out.extend((0..self.len()).map(|i| ((self.words[i / WORD_BITS] >> (i % WORD_BITS)) & 1) as u8));
    }

    /// Wraps packed words as stored by [`Mask::words`]; stray bits past the last pixel are an error.
    pub fn from_words(width: u32, height: u32, words: Vec<u64>) -> Result<Mask> {
        let expected = words_for(width, height);
        if words.len() != expected {
            return Err(Error::BufferSize {
                what: "mask words",
                width,
                height,
                channels: 1,
                expected,
                got: words.len(),
            });
        }
        let mask = Mask { width, height, words };
        let tail_bits = mask.len() % WORD_BITS;
        if tail_bits != 0 && mask.words[expected - 1] >> tail_bits != 0 {
            return Err(Error::MaskSource(format!(
                "packed mask {width}x{height} has bits set past its last pixel"
            )));
        }
        Ok(mask)
    }

    /// The packed words (bit `i % 64` of word `i / 64` is pixel `i`).
    pub fn words(&self) -> &[u64] {
        &self.words
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Number of pixels, `width * height`.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    fn index(&self, x: u32, y: u32) -> usize {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside {self:?}");
        y as usize * self.width as usize + x as usize
    }

    /// Whether pixel `(x, y)` is set.
    pub fn get(&self, x: u32, y: u32) -> bool {
        let i = self.index(x, y);
        (self.words[i / WORD_BITS] >> (i % WORD_BITS)) & 1 == 1
    }

    /// Sets or clears pixel `(x, y)`.
    pub fn set(&mut self, x: u32, y: u32, value: bool) {
        let i = self.index(x, y);
        let bit = 1u64 << (i % WORD_BITS);
        if value {
            self.words[i / WORD_BITS] |= bit;
        } else {
            self.words[i / WORD_BITS] &= !bit;
        }
    }

    /// Number of set pixels (the quantity CDE's visibility gate thresholds).
    pub fn count(&self) -> u32 {
        self.words.iter().map(|w| w.count_ones()).sum()
    }

    /// True when no pixel is set.
    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    fn combine(&self, other: &Mask, op: impl Fn(u64, u64) -> u64) -> Mask {
        assert_eq!(
            (self.width, self.height),
            (other.width, other.height),
            "combining masks of different sizes"
        );
        let words = self.words.iter().zip(&other.words).map(|(&a, &b)| op(a, b)).collect();
        Mask { width: self.width, height: self.height, words }
    }

    /// Pixels set in either mask. Panics if the sizes differ (a broken invariant, not bad input).
    pub fn union(&self, other: &Mask) -> Mask {
        self.combine(other, |a, b| a | b)
    }

    /// Pixels set in both masks. Panics if the sizes differ.
    pub fn intersection(&self, other: &Mask) -> Mask {
        self.combine(other, |a, b| a & b)
    }

    /// Intersection over union; 1.0 when both are empty (they agree perfectly), as the paper's
    /// per-frame IoU needs a value for frames where the object is out of view.
    pub fn iou(&self, other: &Mask) -> f32 {
        assert_eq!((self.width, self.height), (other.width, other.height), "IoU of masks of different sizes");
        let (mut inter, mut union) = (0u32, 0u32);
        for (&a, &b) in self.words.iter().zip(&other.words) {
            inter += (a & b).count_ones();
            union += (a | b).count_ones();
        }
        if union == 0 { 1.0 } else { inter as f32 / union as f32 }
    }

    /// A one-channel image, 255 where set, for PNGs and overlays.
    pub fn to_image(&self) -> Image {
        let data = self.to_bytes().into_iter().map(|b| b * 255).collect();
        Image::from_raw(self.width, self.height, 1, data).expect("mask size matches its image")
    }

    /// Writes the mask as a grey PNG (0 / 255).
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        self.to_image().save_png(path)
    }

    /// Reads a grey PNG; any nonzero pixel is set.
    pub fn load_png(path: impl AsRef<Path>) -> Result<Mask> {
        let image = Image::load_png(path)?;
        if image.channels() != 1 {
            return Err(Error::Channels { channels: image.channels() });
        }
        Mask::from_bytes(image.width(), image.height(), image.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn square(x0: u32, y0: u32, side: u32) -> Mask {
        Mask::from_fn(84, 84, |x, y| (x0..x0 + side).contains(&x) && (y0..y0 + side).contains(&y))
    }

    #[test]
    fn counts_union_intersection_and_iou() {
        let a = square(0, 0, 10); // 100 px
        let b = square(5, 0, 10); // overlaps a in 5x10 = 50 px
        assert_eq!(a.count(), 100);
        assert_eq!(a.intersection(&b).count(), 50);
        assert_eq!(a.union(&b).count(), 150);
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&a), 1.0);
        assert_eq!(a.iou(&square(50, 50, 10)), 0.0);
        assert_eq!(Mask::new(84, 84).iou(&Mask::new(84, 84)), 1.0);
    }

    #[test]
    fn storage_is_bit_packed() {
        assert_eq!(Mask::new(84, 84).words().len(), 111); // 7056 bits / 64
    }

    #[test]
    fn stray_tail_bits_are_rejected() {
        let mut words = vec![0u64; 2];
        words[1] = 1 << 40; // 10x10 = 100 px: bits 36.. of word 1 are past the end
        assert!(Mask::from_words(10, 10, words).is_err());
    }

    #[test]
    fn png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mask = square(3, 7, 20);
        mask.save_png(dir.path().join("m.png")).unwrap();
        assert_eq!(Mask::load_png(dir.path().join("m.png")).unwrap(), mask);
    }

    proptest! {
        #[test]
        fn packed_masks_round_trip(width in 1u32..40, height in 1u32..40, seed in any::<u64>()) {
            let bytes: Vec<u8> = (0..width * height)
                .map(|i| ((seed.rotate_left(i % 64) ^ u64::from(i)) & 1) as u8)
                .collect();
            let mask = Mask::from_bytes(width, height, &bytes).unwrap();
            prop_assert_eq!(mask.to_bytes(), bytes.clone());
            prop_assert_eq!(mask.count() as usize, bytes.iter().filter(|&&b| b == 1).count());
            let again = Mask::from_words(width, height, mask.words().to_vec()).unwrap();
            prop_assert_eq!(again, mask);
        }

        #[test]
        fn iou_is_symmetric_and_bounded(a in any::<u64>(), b in any::<u64>()) {
            let ma = Mask::from_fn(8, 8, |x, y| (a >> (y * 8 + x)) & 1 == 1);
            let mb = Mask::from_fn(8, 8, |x, y| (b >> (y * 8 + x)) & 1 == 1);
            let iou = ma.iou(&mb);
            prop_assert!((0.0..=1.0).contains(&iou));
            prop_assert_eq!(iou, mb.iou(&ma));
        }
    }
}
