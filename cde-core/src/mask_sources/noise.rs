//! `noise:q`: the paper's synthetic-noise masks, ground truth with pixels flipped at random.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;

use super::{check_frame, mix_seed};

/// Ground truth XOR i.i.d. Bernoulli(q) noise, drawn fresh for every frame and every concept.
///
/// The paper says only that its "SN masks are derived from the GT mask by randomly inverting
/// pixels according to a binomial distribution" at "accuracy levels" 0, 0.25, 0.375, 0.5, 0.625
/// and 0.75. **Convention used here:** `q` is the probability that a pixel is flipped, and the
/// paper's accuracy `a` is read as the probability that a pixel is kept, so `q = 1 - a`. Both are
/// printed by [`describe`](MaskSource::describe) and logged when the source is built, so a run's
/// log says which reading produced it. With 84x84 masks the number of flipped pixels is
/// Binomial(7056, q); at `q >= 0.25` about 1764 pixels are set even when the object is out of
/// view, so a visibility gate counting this mask is almost always open (the agent's
/// `cde.gate_source_train = "clean"` counts the ground truth instead).
///
/// `q = 0` is the identity; `q = 1` inverts every pixel. Noise is seeded: the stream restarts from
/// `(seed, episode_seed)` at every [`reset`](MaskSource::reset), so an episode's masks are
/// reproducible.
#[derive(Clone, Debug)]
pub struct SyntheticNoise {
    flip_probability: f64,
    /// A pixel flips when a uniform `u32` draw is below this (`q * 2^32`, exact at 0 and 1).
    flip_threshold: u64,
    seed: u64,
    rng: ChaCha8Rng,
}

impl SyntheticNoise {
    /// Noise with per-pixel flip probability `flip_probability` (q, in `[0, 1]`).
    pub fn new(flip_probability: f64, seed: u64) -> Result<Self> {
        if !(0.0..=1.0).contains(&flip_probability) {
            return Err(Error::MaskSource(format!(
                "flip probability {flip_probability} is outside [0, 1] (q = 1 - accuracy)"
            )));
        }
        let flip_threshold = (flip_probability * 4_294_967_296.0).round() as u64;
        tracing::info!(
            flip_probability,
            accuracy = 1.0 - flip_probability,
            "synthetic mask noise: each pixel flipped with probability q = {flip_probability}; \
             convention: the paper's accuracy a = 1 - q = {}",
            1.0 - flip_probability
        );
        Ok(SyntheticNoise { flip_probability, flip_threshold, seed, rng: ChaCha8Rng::seed_from_u64(seed) })
    }

    /// Noise at the paper's "accuracy" `accuracy`, i.e. flip probability `1 - accuracy`.
    pub fn from_accuracy(accuracy: f64, seed: u64) -> Result<Self> {
        if !(0.0..=1.0).contains(&accuracy) {
            return Err(Error::MaskSource(format!("accuracy {accuracy} is outside [0, 1]")));
        }
        SyntheticNoise::new(1.0 - accuracy, seed)
    }

    /// The per-pixel flip probability q.
    pub fn flip_probability(&self) -> f64 {
        self.flip_probability
    }

    /// The paper's accuracy under this module's convention, `1 - q`.
    pub fn accuracy(&self) -> f64 {
        1.0 - self.flip_probability
    }

    fn corrupt(&mut self, truth: &Mask) -> Mask {
        if self.flip_threshold == 0 {
            return truth.clone();
        }
        let pixels = truth.len();
        let words = truth
            .words()
            .iter()
            .enumerate()
            .map(|(index, &word)| {
                let bits = (pixels - index * 64).min(64);
                let mut flips = 0u64;
                for bit in 0..bits {
                    if u64::from(self.rng.next_u32()) < self.flip_threshold {
                        flips |= 1 << bit;
                    }
                }
                word ^ flips
            })
            .collect();
        Mask::from_words(truth.width(), truth.height(), words).expect("flips stay inside the mask's pixels")
    }
}

impl MaskSource for SyntheticNoise {
    fn describe(&self) -> String {
        format!("noise(q={:.3}, accuracy={:.3})", self.flip_probability, self.accuracy())
    }

    fn reset(&mut self, episode_seed: u64) -> Result<()> {
        self.rng = ChaCha8Rng::seed_from_u64(mix_seed(self.seed, episode_seed));
        Ok(())
    }

    fn masks(&mut self, rgb: &Image, ground_truth: &[Mask]) -> Result<Vec<Mask>> {
        check_frame(rgb, ground_truth)?;
        Ok(ground_truth.iter().map(|truth| self.corrupt(truth)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> (Image, Vec<Mask>) {
        (Image::new(84, 84, 3), vec![Mask::from_fn(84, 84, |x, y| (x / 7 + y / 5) % 3 == 0)])
    }

    #[test]
    fn zero_flip_probability_is_the_identity() {
        let (rgb, truth) = frame();
        let mut source = SyntheticNoise::new(0.0, 9).unwrap();
        for episode in 0..3 {
            source.reset(episode).unwrap();
            assert_eq!(source.masks(&rgb, &truth).unwrap(), truth);
        }
    }

    #[test]
    fn full_flip_probability_inverts() {
        let (rgb, truth) = frame();
        let inverted = Mask::from_fn(84, 84, |x, y| !truth[0].get(x, y));
        let mut source = SyntheticNoise::from_accuracy(0.0, 9).unwrap();
        assert_eq!(source.masks(&rgb, &truth).unwrap(), vec![inverted]);
    }

    #[test]
    fn episodes_are_reproducible_and_frames_fresh() {
        let (rgb, truth) = frame();
        let mut source = SyntheticNoise::new(0.3, 4).unwrap();
        source.reset(11).unwrap();
        let first = source.masks(&rgb, &truth).unwrap();
        let second = source.masks(&rgb, &truth).unwrap();
        assert_ne!(first, second, "noise must be drawn fresh per frame");
        source.reset(11).unwrap();
        assert_eq!(source.masks(&rgb, &truth).unwrap(), first);
        source.reset(12).unwrap();
        assert_ne!(source.masks(&rgb, &truth).unwrap(), first);
    }

    #[test]
    fn out_of_range_parameters_are_refused() {
        assert!(SyntheticNoise::new(-0.1, 0).is_err());
        assert!(SyntheticNoise::new(f64::NAN, 0).is_err());
        assert!(SyntheticNoise::from_accuracy(1.5, 0).is_err());
    }
}
