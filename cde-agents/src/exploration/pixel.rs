//! RGBM's shaping reward (PR in the ablation table): r = k·(#mask pixels)/(H·W), averaged over
//! concepts, from the given masks of the newest frame ([ASSUMPTION]: the paper gives no exact form).
//! It rewards a visible target object, and with noisy masks it rewards the noise: the weakness the
//! paper reports. By default it is paid at collection time, on the unshifted given masks of
//! o_{t+1} ([ASSUMPTION], as CDE's r_int in the paper's Algorithm 1); with
//! `intrinsic_timing = update`, on the sampled batch's `frame`.

use burn::tensor::{Tensor, TensorData};

use crate::config::RewardFrame;
use crate::error::{Error, Result};
use crate::exploration::{CollectionInput, Exploration, ExplorationInput, ExplorationOutput};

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

    fn rewards_at_collection(&self) -> bool {
        true
    }

    fn collection_reward(&mut self, input: &CollectionInput<'_>) -> Result<Option<Tensor<1>>> {
        let [count, _, _, _] = input.next_obs.dims();
        if input.num_concepts == 0 || input.next_masks.is_empty() {
            return Err(no_masks("the new observation has no given masks (num_concepts = 0); run with a mask source"));
        }
        let reward = self.reward(input.next_masks, count);
        Ok(Some(Tensor::<1>::from_data(TensorData::new(reward, [count]), input.device)))
    }

    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> Result<ExplorationOutput> {
        let batch = input.batch;
        if batch.num_concepts == 0 {
            return Err(no_masks("the batch has no masks (num_concepts = 0); sample from a replay that stores them"));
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

fn no_masks(message: &str) -> Error {
    Error::Exploration { name: "pixel".to_owned(), message: message.to_owned() }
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
