//! The exploration extension point: one trait through which every intrinsic reward and every
//! auxiliary loss reaches the DrQ-v2 update. CDE's reconstruction reward ([`ReconstructionReward`]),
//! DRND ([`Drnd`]) and the RGBM pixel-count reward ([`PixelReward`]) are implemented through it,
//! and a method defined outside this crate plugs in the same way
//! (`xtask/examples/train_rnd.rs` adds plain RND and trains it).
//!
//! **When the reward is computed** (`AgentConfig::intrinsic_timing`). With `collect`, the paper's
//! Algorithm 1 and the default, a method that [`Exploration::rewards_at_collection`] computes its
//! reward in [`Exploration::collection_reward`] right after each env step, on the new observation
//! o_{t+1} ([`CollectionInput`]: no augmentation, the current networks, the given mask of o_{t+1},
//! CDE's per-sample reconstruction loss of it). The loop stores it with the transition and the
//! replay's n-step return sums r_env + r_int per step. A method that does not reward at
//! collection (the default, e.g. RND in `xtask/examples/train_rnd.rs`), and every method with `update`, has its
//! reward computed on each replay batch instead, as below.
//!
//! Within [`crate::Agent::update`], before the critic step, every method's
//! [`Exploration::evaluate`] sees the batch, the network input, the encoder's features and (for
//! the CDE variants) the per-sample reconstruction losses. Its intrinsic reward (`[B]`, no
//! gradient) is added to the batch's n-step reward in the TD target unless the method rewarded at
//! collection ([`ExplorationInput::reward_at_update`] says which); its auxiliary loss (a scalar
//! in the autodiff graph) is added to the critic's loss, so one backward serves both. Afterwards
//! [`Exploration::apply_gradients`] lets the method take its own parameters' gradients and step
//! its own optimizer. The encoder's gradients (including any from an auxiliary loss on
//! `features`) stay with the agent's encoder optimizer.

mod drnd;
mod pixel;
mod recon;

pub use drnd::{Drnd, drnd_bonus};
pub use pixel::PixelReward;
pub use recon::ReconstructionReward;

use burn::tensor::{Device, Gradients, Tensor};
use cde_core::Batch;

use crate::error::{Error, Result};
use crate::record::StateRecord;

/// Per-sample reconstruction losses of the CDE variants' mask decoder, without gradient.
#[derive(Clone, Debug)]
pub struct ReconstructionLoss {
    /// BCE of the masks predicted for `obs` against the given (shifted) masks, `[B]`.
    pub obs: Tensor<1>,
    /// The same for `next_obs`, `[B]`, when some method asked for it
    /// ([`Exploration::needs_next_reconstruction`]).
    pub next_obs: Option<Tensor<1>>,
}

/// What an exploration method sees of one update.
pub struct ExplorationInput<'a> {
    /// The replay batch as sampled: u8 frames, given masks, n-step rewards.
    pub batch: &'a Batch,
    /// The agent step of this update.
    pub step: u64,
    /// The encoder's input for `obs`: `[B, C_in, H, W]`, raw 0..=255 values as f32 (RGB, plus
    /// the masks as 0/255 channels for RGBM), on [`ExplorationInput::device`].
    pub obs: &'a Tensor<4>,
    /// The same for `next_obs`.
    pub next_obs: &'a Tensor<4>,
    /// Channels of one frame in `obs` (3, or 3 + C for RGBM); the newest frame is the last
    /// `channels_per_frame` channels.
    pub channels_per_frame: usize,
    /// The encoder's features of `obs`, `[B, repr_dim]`, in the autodiff graph: an auxiliary
    /// loss built on them trains the encoder.
    pub features: &'a Tensor<2>,
    /// Reconstruction losses (CDE variants only).
    pub reconstruction: Option<&'a ReconstructionLoss>,
    /// The device without autodiff (where `obs` lives and intrinsic rewards are expected).
    pub device: &'a Device,
    /// The same device with autodiff, for trainable parameters.
    pub train_device: &'a Device,
    /// Whether the update adds this method's intrinsic reward to the TD target. `false` when the
    /// method rewarded at collection time: its [`ExplorationOutput::intrinsic_reward`] is then
    /// only reported, so a method may skip computing it (and must not update reward statistics
    /// from it twice).
    pub reward_at_update: bool,
}

/// What an exploration method sees right after an env step, to reward the transition that led to
/// the new observation o_{t+1} (paper, Algorithm 1, lines 4-8). `N` observations at once (1 in
/// the training loop).
pub struct CollectionInput<'a> {
    /// The agent step of the transition being rewarded.
    pub step: u64,
    /// The encoder's input for o_{t+1}, `[N, C_in, H, W]`, raw 0..=255 values as f32, not
    /// augmented, on [`CollectionInput::device`].
    pub next_obs: &'a Tensor<4>,
    /// Channels of one frame in `next_obs`; the newest frame is the last `channels_per_frame`.
    pub channels_per_frame: usize,
    /// The given masks of the newest frame of o_{t+1}, `[N, C, H, W]` 0/1 bytes, unshifted (empty
    /// when the run has no mask source).
    pub next_masks: &'a [u8],
    /// `C`, concepts per frame (0 without masks).
    pub num_concepts: usize,
    /// BCE of the decoder's prediction from c+(o_{t+1}) against `next_masks`, per observation,
    /// `[N]` (CDE variants only).
    pub reconstruction: Option<&'a Tensor<1>>,
    /// The device without autodiff (where `next_obs` lives and rewards are expected).
    pub device: &'a Device,
}

impl CollectionInput<'_> {
    /// The newest frame of `next_obs`: `[N, channels_per_frame, H, W]`.
    pub fn last_frame(&self) -> Tensor<4> {
        let [_, channels, _, _] = self.next_obs.dims();
        self.next_obs.clone().narrow(1, channels - self.channels_per_frame, self.channels_per_frame)
    }
}

impl ExplorationInput<'_> {
    /// The newest frame of `obs` (or of `next_obs` when `next` is true): `[B, channels_per_frame,
    /// H, W]`.
    pub fn last_frame(&self, next: bool) -> Tensor<4> {
        let obs = if next { self.next_obs } else { self.obs };
        let [_, channels, _, _] = obs.dims();
        obs.clone().narrow(1, channels - self.channels_per_frame, self.channels_per_frame)
    }
}

/// What an exploration method returns for one update. Most methods return an intrinsic reward
/// and report its mean: [`ExplorationOutput::reward`], plus [`with_auxiliary_loss`] and
/// [`with_metric`] for the rest.
///
/// [`with_auxiliary_loss`]: ExplorationOutput::with_auxiliary_loss
/// [`with_metric`]: ExplorationOutput::with_metric
#[derive(Default)]
pub struct ExplorationOutput {
    /// Added to the batch's n-step reward: `[B]`, without gradient, on the input's `device`.
    pub intrinsic_reward: Option<Tensor<1>>,
    /// Added to the critic's loss before the backward: a `[1]` tensor in the autodiff graph.
    pub auxiliary_loss: Option<Tensor<1>>,
    /// Scalars to report, each `[1]`; named `<name>/<metric>` in the update's metrics.
    pub metrics: Vec<(String, Tensor<1>)>,
}

impl ExplorationOutput {
    /// The intrinsic reward `reward` (`[B]`, without gradient, on the input's `device`), with its
    /// batch mean reported as the metric `metric` (`<name>/<metric>` in the update's metrics).
    pub fn reward(metric: impl Into<String>, reward: Tensor<1>) -> ExplorationOutput {
        ExplorationOutput {
            metrics: vec![(metric.into(), reward.clone().mean())],
            intrinsic_reward: Some(reward),
            auxiliary_loss: None,
        }
    }

    /// Adds an auxiliary loss (a `[1]` tensor in the autodiff graph, added to the critic's loss).
    pub fn with_auxiliary_loss(self, loss: Tensor<1>) -> ExplorationOutput {
        ExplorationOutput { auxiliary_loss: Some(loss), ..self }
    }

    /// Adds a scalar (`[1]`) to report as `<name>/<metric>`.
    pub fn with_metric(mut self, metric: impl Into<String>, value: Tensor<1>) -> ExplorationOutput {
        self.metrics.push((metric.into(), value));
        self
    }
}

/// An exploration method: an intrinsic reward and/or an auxiliary loss computed on each replay
/// batch. See the module docs for where each part enters the update.
pub trait Exploration: Send {
    /// A short name, the namespace of its metrics and checkpoint entries (`drnd`, `rnd`, ...).
    /// Unique within one agent.
    fn name(&self) -> &str;

    /// A loggable description with its parameters, e.g. `drnd(targets=5, alpha=0.95)`.
    fn describe(&self) -> String;

    /// Whether [`ExplorationInput::reconstruction`] should carry the `next_obs` losses too
    /// (they cost a decoder pass). Default: no.
    fn needs_next_reconstruction(&self) -> bool {
        false
    }

    /// Whether this method computes its intrinsic reward at collection time
    /// ([`Exploration::collection_reward`]) when the agent's `intrinsic_timing` is `collect`.
    /// Default: no, the reward is computed on replay batches in [`Exploration::evaluate`].
    fn rewards_at_collection(&self) -> bool {
        false
    }

    /// The intrinsic reward of the transitions that led to `input`'s observations, `[N]` without
    /// gradient on `input.device`; called after every env step when
    /// [`Exploration::rewards_at_collection`] and the timing is `collect`. Default: none.
    fn collection_reward(&mut self, input: &CollectionInput<'_>) -> Result<Option<Tensor<1>>> {
        let _ = input;
        Ok(None)
    }

    /// Computes this batch's intrinsic reward, auxiliary loss and metrics.
    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> Result<ExplorationOutput>;

    /// Called after the backward of the combined loss, with the gradients the agent's own
    /// networks have not taken: remove this method's parameters' gradients and step its
    /// optimizer. Default: nothing to train.
    fn apply_gradients(&mut self, grads: &mut Gradients) -> Result<()> {
        let _ = grads;
        Ok(())
    }

    /// Writes everything a resumed run needs (networks, optimizer moments, statistics, random
    /// state) into `record`, under names starting with [`Exploration::name`] and a dot
    /// (`drnd.predictor`, so the checkpoint's safetensors names read as module paths). Default:
    /// nothing, for a stateless method.
    fn save_state(&self, record: &mut StateRecord) -> Result<()> {
        let _ = record;
        Ok(())
    }

    /// Restores what [`Exploration::save_state`] wrote, removing it from `record`. Default:
    /// nothing, for a stateless method.
    fn load_state(&mut self, record: &mut StateRecord) -> Result<()> {
        let _ = record;
        Ok(())
    }
}

/// What the exploration methods give one update.
pub(crate) struct UpdateTerms {
    /// The TD target's intrinsic reward `[B]`: the batch's stored n-step sum plus every
    /// update-time reward.
    pub(crate) intrinsic: Tensor<1>,
    /// The auxiliary losses, in the autodiff graph, added to the critic's loss.
    pub(crate) auxiliary: Vec<Tensor<1>>,
    /// `NAME/METRIC` scalars, `[1]` each, without gradient.
    pub(crate) metrics: Vec<(String, Tensor<1>)>,
}

/// Runs every method's [`Exploration::evaluate`] on one update, in order. With `collect`
/// (`intrinsic_timing = collect`), a method that rewarded at collection adds no reward here:
/// its reward is already in `stored`, the batch's n-step `intrinsic_reward` `[B]`.
pub(crate) fn evaluate_at_update(
    explorations: &mut [Box<dyn Exploration>],
    input: &ExplorationInput<'_>,
    collect: bool,
    stored: Tensor<1>,
) -> Result<UpdateTerms> {
    let b = input.batch.batch_size;
    let mut terms = UpdateTerms { intrinsic: stored, auxiliary: Vec::new(), metrics: Vec::new() };
    for exploration in explorations {
        let reward_at_update = !(collect && exploration.rewards_at_collection());
        let output = exploration.evaluate(&ExplorationInput { reward_at_update, ..*input })?;
        let name = exploration.name().to_owned();
        if let Some(reward) = output.intrinsic_reward.filter(|_| reward_at_update) {
            let reward = reward.without_autodiff();
            if reward.dims() != [b] {
                return Err(Error::Exploration {
                    name,
                    message: format!("intrinsic reward has shape {:?}, expected [{b}]", reward.dims()),
                });
            }
            terms.intrinsic = terms.intrinsic.add(reward);
        }
        terms.auxiliary.extend(output.auxiliary_loss);
        for (metric, value) in output.metrics {
            terms.metrics.push((format!("{name}/{metric}"), value.detach().without_autodiff().reshape([1])));
        }
    }
    Ok(terms)
}

/// The collection-time reward of `count` new observations, summed over the methods that
/// [`Exploration::rewards_at_collection`], `[N]` (paper, Algorithm 1, lines 4-8).
pub(crate) fn collection_rewards(
    explorations: &mut [Box<dyn Exploration>],
    input: &CollectionInput<'_>,
    count: usize,
) -> Result<Vec<f32>> {
    let mut total = vec![0.0f32; count];
    for exploration in explorations.iter_mut().filter(|e| e.rewards_at_collection()) {
        let Some(reward) = exploration.collection_reward(input)? else { continue };
        if reward.dims() != [count] {
            return Err(Error::Exploration {
                name: exploration.name().to_owned(),
                message: format!("collection-time reward has shape {:?}, expected [{count}]", reward.dims()),
            });
        }
        let values: Vec<f32> = reward.into_data().try_to_vec().expect("f32 rewards");
        for (sum, value) in total.iter_mut().zip(values) {
            *sum += value;
        }
    }
    Ok(total)
}
