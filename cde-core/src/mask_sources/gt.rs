//! `gt`: the renderer's exact masks, passed through.

use crate::error::Result;
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;

use super::check_frame;

/// The ground-truth source: the agent is given exactly what the renderer's id pass says.
///
/// The upper bound of every comparison in the paper (its "GT masks", from MuJoCo's segmentation).
#[derive(Clone, Copy, Debug, Default)]
pub struct GroundTruthMasks;

impl GroundTruthMasks {
    /// The pass-through source.
    pub fn new() -> Self {
        GroundTruthMasks
    }
}

impl MaskSource for GroundTruthMasks {
    fn describe(&self) -> String {
        "gt".to_owned()
    }

    fn reset(&mut self, _episode_seed: u64) -> Result<()> {
        Ok(())
    }

    fn masks(&mut self, rgb: &Image, ground_truth: &[Mask]) -> Result<Vec<Mask>> {
        check_frame(rgb, ground_truth)?;
        Ok(ground_truth.to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_ground_truth_through() {
        let rgb = Image::new(6, 4, 3);
        let truth = vec![Mask::from_fn(6, 4, |x, y| x == y), Mask::new(6, 4)];
        let mut source = GroundTruthMasks::new();
        source.reset(3).unwrap();
        assert_eq!(source.masks(&rgb, &truth).unwrap(), truth);
    }

    #[test]
    fn refuses_masks_of_another_size() {
        let err = GroundTruthMasks::new().masks(&Image::new(6, 4, 3), &[Mask::new(4, 6)]).unwrap_err();
        assert_eq!(err.to_string(), "size mismatch: 6x4 vs 4x6");
    }
}
