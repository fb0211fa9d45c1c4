//! RGBM's shaping reward (PR in the ablation table): r = k·(#mask pixels)/(H·W), averaged over
//! concepts, from the given masks of the newest frame (spec §4.2). It rewards a visible target
//! object, and with noisy masks it rewards the noise: the weakness the paper reports.

use burn::tensor::{Tensor, TensorData};

use crate::config::RewardFrame;
use crate::error::{Error, Result};
use crate::exploration::{Exploration, ExplorationInput, ExplorationOutput};

/// The pixel-count reward. Stateless.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelReward {
    coef: f64,
    frame: RewardFrame,
}

impl PixelReward {
    /// `coef` is k (the reward lies in [0, k]); `frame` picks the masks of `obs` or `next_obs`.
    pub fn new(coef: f64, frame: RewardFrame) -> PixelReward {
        PixelReward { coef, frame }
    }

    /// The reward of each sample from the newest frame's masks `[B, C, H, W]` (0/1 bytes).
    pub fn reward(&self, masks: &[u8], batch_size: usize) -> Vec<f32> {
        let per_sample = masks.len() / batch_size.max(1);
        masks
            .chunks(per_sample.max(1))
            .take(batch_size)
            .map(|sample| {
                let on = sample.iter().filter(|&&m| m != 0).count();
                (self.coef * on as f64 / per_sample as f64) as f32
            })
            .collect()
    }
}

impl Exploration for PixelReward {
    fn name(&self) -> &str {
        "pixel"
    }

    fn describe(&self) -> String {
        format!("pixel_reward(coef={}, frame={:?})", self.coef, self.frame)
    }

    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> Result<ExplorationOutput> {
        let batch = input.batch;
        if batch.num_concepts == 0 {
            return Err(Error::Exploration {
                name: "pixel".to_owned(),
                message: "the batch has no masks (num_concepts = 0); sample from a replay that stores them".to_owned(),
            });
        }
        let masks = match self.frame {
            RewardFrame::Obs => batch.last_obs_masks(),
            RewardFrame::NextObs => batch.last_next_obs_masks(),
        };
        let reward = self.reward(&masks, batch.batch_size);
        let reward = Tensor::<1>::from_data(TensorData::new(reward, [batch.batch_size]), input.device);
        Ok(ExplorationOutput::reward("reward", reward))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_is_the_visible_fraction_times_k() {
        let reward = PixelReward::new(2.0, RewardFrame::Obs);
        // Two samples of one concept on a 2x2 frame: 1 and 4 pixels on.
        let masks = [1u8, 0, 0, 0, 1, 1, 1, 1];
        assert_eq!(reward.reward(&masks, 2), vec![0.5, 2.0]);
    }
}
