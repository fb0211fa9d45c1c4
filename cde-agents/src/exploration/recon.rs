//! CDE's intrinsic reward: r_int = γ·clip(L_recons, 0, 1) per sample (paper eq. 5), computed
//! from the mask decoder's per-sample BCE, so states whose concept the decoder has not yet
//! learned to reconstruct pay more. By default at collection time, on o_{t+1} against its given
//! mask (paper, Algorithm 1); with `intrinsic_timing = update`, on the sampled batch's
//! `reward_frame`.

use crate::config::RewardFrame;
use crate::error::{Error, Result};
use burn::tensor::Tensor;

use crate::exploration::{CollectionInput, Exploration, ExplorationInput, ExplorationOutput};

/// The reconstruction reward (RR in the ablation table). Stateless: the decoder it reads belongs
/// to the agent's concept model.
#[derive(Clone, Debug, PartialEq)]
pub struct ReconstructionReward {
    gamma: f64,
    frame: RewardFrame,
}

impl ReconstructionReward {
    /// `gamma` scales the clipped loss (so the reward lies in [0, gamma]); `frame` says whether
    /// the loss of `obs` or of `next_obs` is used.
    pub fn new(gamma: f64, frame: RewardFrame) -> ReconstructionReward {
        ReconstructionReward { gamma, frame }
    }
}

impl Exploration for ReconstructionReward {
    fn name(&self) -> &str {
        "cde"
    }

    fn describe(&self) -> String {
        format!("reconstruction_reward(gamma={}, frame={:?})", self.gamma, self.frame)
    }

    fn needs_next_reconstruction(&self) -> bool {
        self.frame == RewardFrame::NextObs
    }

    fn rewards_at_collection(&self) -> bool {
        true
    }

    fn collection_reward(&mut self, input: &CollectionInput<'_>) -> Result<Option<Tensor<1>>> {
        let loss = input.reconstruction.ok_or_else(|| Error::Exploration {
            name: "cde".to_owned(),
            message: "needs the reconstruction loss of o_{t+1} from a concept head".to_owned(),
        })?;
        Ok(Some(self.reward(loss.clone())))
    }

    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> Result<ExplorationOutput> {
        let error = |message: &str| Error::Exploration { name: "cde".to_owned(), message: message.to_owned() };
        let losses = input.reconstruction.ok_or_else(|| error("needs the reconstruction losses of a concept head"))?;
        let loss = match self.frame {
            RewardFrame::Obs => losses.obs.clone(),
            RewardFrame::NextObs => {
                losses.next_obs.clone().ok_or_else(|| error("needs the next_obs reconstruction losses"))?
            }
        };
        Ok(ExplorationOutput::reward("reconstruction_reward", self.reward(loss)))
    }
}

impl ReconstructionReward {
    /// γ·clip(L_recons, 0, 1) of each sample's BCE.
    fn reward(&self, loss: Tensor<1>) -> Tensor<1> {
        loss.clamp(0.0, 1.0).mul_scalar(self.gamma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exploration::ReconstructionLoss;
    use burn::tensor::{Device, Tensor, TensorData};

    #[test]
    fn reward_is_the_clipped_loss_times_gamma() {
        let device = Device::flex();
        let losses = vec![0.0f32, 0.25, 0.999, 1.0, 3.5, 40.0];
        let b = losses.len();
        let reconstruction = ReconstructionLoss {
            obs: Tensor::from_data(TensorData::new(losses.clone(), [b]), &device),
            next_obs: Some(Tensor::zeros([b], &device)),
        };
        let batch = cde_core::Batch::default();
        let obs = Tensor::<4>::zeros([b, 3, 1, 1], &device);
        let features = Tensor::<2>::zeros([b, 1], &device);
        let train_device = device.clone().autodiff();
        let input = ExplorationInput {
            batch: &batch,
            step: 0,
            obs: &obs,
            next_obs: &obs,
            channels_per_frame: 3,
            features: &features,
            reconstruction: Some(&reconstruction),
            device: &device,
            train_device: &train_device,
            reward_at_update: true,
        };
        let gamma = 0.3;
        let out = ReconstructionReward::new(gamma, RewardFrame::Obs).evaluate(&input).unwrap();
        let reward: Vec<f32> = out.intrinsic_reward.unwrap().into_data().try_to_vec().unwrap();
        for (r, l) in reward.iter().zip(&losses) {
            assert!((0.0..=gamma as f32).contains(r), "{r} outside [0, {gamma}]");
            assert!((r - gamma as f32 * l.min(1.0)).abs() < 1e-6);
        }
        assert!(out.auxiliary_loss.is_none());
        // The next_obs variant reads the other losses; without a concept head it is an error.
        let out = ReconstructionReward::new(gamma, RewardFrame::NextObs).evaluate(&input).unwrap();
        let reward: Vec<f32> = out.intrinsic_reward.unwrap().into_data().try_to_vec().unwrap();
        assert!(reward.iter().all(|r| *r == 0.0));
        let input = ExplorationInput { reconstruction: None, ..input };
        assert!(ReconstructionReward::new(gamma, RewardFrame::Obs).evaluate(&input).is_err());

        // At collection time the same formula applies to the loss of o_{t+1}.
        let loss = Tensor::<1>::from_data(TensorData::new(losses.clone(), [b]), &device);
        let collection = CollectionInput {
            step: 0,
            next_obs: &obs,
            channels_per_frame: 3,
            next_masks: &[],
            num_concepts: 0,
            reconstruction: Some(&loss),
            device: &device,
        };
        let mut method = ReconstructionReward::new(gamma, RewardFrame::Obs);
        assert!(method.rewards_at_collection());
        let reward: Vec<f32> = method.collection_reward(&collection).unwrap().unwrap().into_data().try_to_vec().unwrap();
        for (r, l) in reward.iter().zip(&losses) {
            assert!((r - gamma as f32 * l.min(1.0)).abs() < 1e-6);
        }
        assert!(method.collection_reward(&CollectionInput { reconstruction: None, ..collection }).is_err());
    }
}
