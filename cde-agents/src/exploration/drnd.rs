//! Distributional Random Network Distillation (yk7333/DRND `online/agents.py`, `online/model.py`),
//! adapted to DrQ-v2's replay batches ([ASSUMPTION]: the paper's port is unknown): N frozen random
//! targets and one predictor on the per-pixel-normalised newest frame, the two-term bonus, a
//! predictor loss on a random fraction of the batch, and the bonus divided by a running std of
//! bonuses (URLB's RMS).
//!
//! The predictor and both running statistics (per-pixel input, bonus) are updated on replay
//! batches, whose samples are decorrelated. By default the reward itself is paid at collection
//! time, as DRND's rollouts pay it: the bonus of o_{t+1} without augmentation, normalised with
//! the statistics as they stand. [ASSUMPTION] Until the first update has initialised them (the
//! seed phase of uniform actions, which plays the part of DRND's random-policy initialisation
//! of its normaliser), the collection-time reward is 0: with URLB's prior (var 1, count 1e-4) the
//! first bonuses would be paid unnormalised, and a running std of the strongly correlated
//! consecutive frames would be near 0 and pay huge rewards.

use burn::module::Module;
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::optim::GradientsParams;
use burn::tensor::activation::{leaky_relu, relu};
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::{Adam, AdamConfig};
use crate::config::{DrndConfig, DrndInput, RewardFrame, drnd_sizes};
use crate::error::{Error, Result};
use crate::exploration::{CollectionInput, Exploration, ExplorationInput, ExplorationOutput};
use crate::init::{LayerInit, RELU_GAIN};
use crate::record::StateRecord;
use crate::rng::RngState;

/// LeakyReLU slope of DRND's convs (PyTorch's default).
const LEAKY_SLOPE: f64 = 0.01;
/// URLB's initial count of a running mean/std (`epsilon=1e-4`).
const RMS_EPS_COUNT: f64 = 1e-4;
/// Floor of the targets' variance in the bonus' second term: [ASSUMPTION] guards 0/0, which the
/// source leaves as NaN.
const VARIANCE_FLOOR: f64 = 1e-12;
/// Added to a std before dividing by it.
const STD_EPS: f64 = 1e-8;

/// Atari's conv stack: Conv(c -> 32, 8x8/4), Conv(32 -> 64, 4x4/2), Conv(64 -> 64, 3x3/1), each
/// followed by a LeakyReLU, flattened.
#[derive(Module, Debug)]
struct AtariConvs {
    convs: Vec<Conv2d>,
}

impl AtariConvs {
    fn init(init: &mut LayerInit, in_channels: usize) -> AtariConvs {
        AtariConvs {
            convs: vec![
                init.conv2d(in_channels, 32, 8, 4, RELU_GAIN),
                init.conv2d(32, 64, 4, 2, RELU_GAIN),
                init.conv2d(64, 64, 3, 1, RELU_GAIN),
            ],
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = x;
        for conv in &self.convs {
            x = leaky_relu(conv.forward(x), LEAKY_SLOPE);
        }
        let [batch, c, h, w] = x.dims();
        x.reshape([batch, c * h * w])
    }
}

/// A frozen random target: the convs, then Linear(flat -> d).
#[derive(Module, Debug)]
struct Target {
    convs: AtariConvs,
    fc: Linear,
}

/// The predictor: the convs, then Linear(flat -> d), ReLU, Linear(d -> d), ReLU, Linear(d -> d).
#[derive(Module, Debug)]
struct Predictor {
    convs: AtariConvs,
    layers: Vec<Linear>,
}

impl Predictor {
    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = self.convs.forward(x);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}

/// URLB's running mean and variance of a scalar (`utils.RMS`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct ScalarRms {
    mean: f64,
    var: f64,
    count: f64,
}

impl ScalarRms {
    fn new() -> ScalarRms {
        ScalarRms { mean: 0.0, var: 1.0, count: RMS_EPS_COUNT }
    }

    /// `M' = M + delta·bs/(n+bs)`, `S' = (S·n + var·bs + delta²·n·bs/(n+bs)) / (n+bs)`.
    fn update(&mut self, values: &[f64]) {
        let bs = values.len() as f64;
        if bs == 0.0 {
            return;
        }
        let batch_mean = values.iter().sum::<f64>() / bs;
        let batch_var = values.iter().map(|v| (v - batch_mean).powi(2)).sum::<f64>() / bs;
        let delta = batch_mean - self.mean;
        let total = self.count + bs;
        self.mean += delta * bs / total;
        self.var = (self.var * self.count + batch_var * bs + delta * delta * self.count * bs / total) / total;
        self.count = total;
    }
}

/// DRND's bonus for each sample, summed over the d output dimensions (HEAD code):
/// `α·Σ_j (f_j - μ_j)² + (1-α)·Σ_j sqrt(clip(|f_j² - μ_j²| / (B2_j - μ_j²), 1e-6, 1))`, with μ and
/// B2 the mean and mean square of the N targets' outputs.
///
/// # Shapes
/// - `predicted`: `[B, d]`; `targets`: `[N, B, d]`; output `[B]`
pub fn drnd_bonus(predicted: Tensor<2>, targets: Tensor<3>, alpha: f64) -> Tensor<1> {
    let [_, batch, d] = targets.dims();
    let mu = targets.clone().mean_dim(0).reshape([batch, d]);
    let second_moment = targets.square().mean_dim(0).reshape([batch, d]);
    let b1 = predicted.clone().sub(mu.clone()).square().sum_dim(1).reshape([batch]);
    let mu_sq = mu.square();
    let variance = second_moment.sub(mu_sq.clone()).clamp_min(VARIANCE_FLOOR);
    let ratio = predicted.square().sub(mu_sq).abs().div(variance);
    let b2 = ratio.clamp(1e-6, 1.0).sqrt().sum_dim(1).reshape([batch]);
    b1.mul_scalar(alpha).add(b2.mul_scalar(1.0 - alpha))
}

/// DRND as an [`Exploration`] method.
pub struct Drnd {
    config: DrndConfig,
    channels: usize,
    device: Device,
    train_device: Device,
    targets: Vec<Target>,
    predictor: Predictor,
    adam: Adam,
    /// Per-pixel running mean and variance of the input, `[1, c, H, W]`, and the count.
    obs_mean: Tensor<4>,
    obs_var: Tensor<4>,
    obs_count: f64,
    reward_rms: ScalarRms,
    rng: ChaCha8Rng,
}

impl Drnd {
    /// DRND for an agent whose input has `input_channels` channels, `channels_per_frame` of them
    /// per frame, on `image_size` frames; `rng` draws the networks and then the per-update choices.
    pub fn new(
        config: &DrndConfig,
        input_channels: usize,
        channels_per_frame: usize,
        image_size: usize,
        device: &Device,
        mut rng: ChaCha8Rng,
    ) -> Result<Drnd> {
        let Some([_, _, _, side]) = drnd_sizes(image_size) else {
            return Err(Error::config("image_size", format!("is {image_size}, DRND needs at least 36")));
        };
        let channels = match config.input {
            DrndInput::LastFrame => channels_per_frame,
            DrndInput::Stack => input_channels,
        };
        let device = device.clone().without_autodiff();
        let train_device = device.clone().autodiff();
        let flat = 64 * side * side;
        let d = config.output_dim;
        let targets = (0..config.num_targets)
            .map(|_| {
                let mut init = LayerInit { rng: &mut rng, device: &device };
                Target { convs: AtariConvs::init(&mut init, channels), fc: init.linear(flat, d, RELU_GAIN) }
            })
            .collect();
        let mut init = LayerInit { rng: &mut rng, device: &train_device };
        let predictor = Predictor {
            convs: AtariConvs::init(&mut init, channels),
            layers: vec![init.linear(flat, d, RELU_GAIN), init.linear(d, d, RELU_GAIN), init.linear(d, d, RELU_GAIN)],
        };
        let shape = [1, channels, image_size, image_size];
        Ok(Drnd {
            config: config.clone(),
            channels,
            obs_mean: Tensor::zeros(shape, &device),
            obs_var: Tensor::ones(shape, &device),
            obs_count: RMS_EPS_COUNT,
            reward_rms: ScalarRms::new(),
            adam: Adam::new(AdamConfig::new(config.lr, 1e-8)),
            targets,
            predictor,
            device,
            train_device,
            rng,
        })
    }

    /// `x` `[B, c, H, W]` normalised with the per-pixel statistics as they stand and clipped to
    /// ±obs_clip.
    fn normalised(&self, x: Tensor<4>) -> Tensor<4> {
        let std = self.obs_var.clone().sqrt().add_scalar(STD_EPS);
        x.sub(self.obs_mean.clone()).div(std).clamp(-self.config.obs_clip, self.config.obs_clip)
    }

    /// Whether a replay batch has initialised the statistics (the first update).
    fn statistics_initialised(&self) -> bool {
        self.reward_rms.count >= 1.0
    }

    /// The input DRND sees of an agent input `obs` `[B, C_in, H, W]` whose frames have
    /// `channels_per_frame` channels: its newest frame or the whole stack.
    fn input_of(&self, obs: &Tensor<4>, channels_per_frame: usize) -> Result<Tensor<4>> {
        let [_, channels, _, _] = obs.dims();
        let x = match self.config.input {
            DrndInput::LastFrame => obs.clone().narrow(1, channels - channels_per_frame, channels_per_frame),
            DrndInput::Stack => obs.clone(),
        };
        let [_, got, _, _] = x.dims();
        if got != self.channels {
            return Err(Error::Exploration {
                name: "drnd".to_owned(),
                message: format!("built for {} input channels, got {got}", self.channels),
            });
        }
        Ok(x.without_autodiff())
    }

    /// Updates the per-pixel statistics with `x` `[B, c, H, W]`, then returns `x` normalised and
    /// clipped to ±obs_clip.
    fn normalise(&mut self, x: Tensor<4>) -> Tensor<4> {
        let [batch, _, _, _] = x.dims();
        let bs = batch as f64;
        let batch_mean = x.clone().mean_dim(0);
        let batch_var = x.clone().var_bias(0);
        let delta = batch_mean.sub(self.obs_mean.clone());
        let total = self.obs_count + bs;
        let n = self.obs_count;
        self.obs_mean = self.obs_mean.clone().add(delta.clone().mul_scalar(bs / total));
        self.obs_var = self
            .obs_var
            .clone()
            .mul_scalar(n)
            .add(batch_var.mul_scalar(bs))
            .add(delta.square().mul_scalar(n * bs / total))
            .div_scalar(total);
        self.obs_count = total;
        self.normalised(x)
    }

    fn target_outputs(&self, x: &Tensor<4>) -> Tensor<3> {
        let outputs: Vec<Tensor<3>> = self.targets.iter().map(|t| t.fc.forward(t.convs.forward(x.clone())).unsqueeze_dim(0)).collect();
        Tensor::cat(outputs, 0)
    }
}

impl Exploration for Drnd {
    fn name(&self) -> &str {
        "drnd"
    }

    fn describe(&self) -> String {
        format!(
            "drnd(targets={}, alpha={}, d={}, input={:?}, frame={:?}, coef={})",
            self.config.num_targets, self.config.alpha, self.config.output_dim, self.config.input, self.config.reward_frame, self.config.coef
        )
    }

    fn rewards_at_collection(&self) -> bool {
        true
    }

    fn collection_reward(&mut self, input: &CollectionInput<'_>) -> Result<Option<Tensor<1>>> {
        let x = self.input_of(input.next_obs, input.channels_per_frame)?;
        let [count, _, _, _] = x.dims();
        if !self.statistics_initialised() {
            return Ok(Some(Tensor::zeros([count], &self.device)));
        }
        let x = self.normalised(x);
        let predicted = self.predictor.valid().forward(x.clone());
        let bonus = drnd_bonus(predicted, self.target_outputs(&x), self.config.alpha);
        Ok(Some(bonus.mul_scalar(self.config.coef / (self.reward_rms.var.sqrt() + STD_EPS))))
    }

    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> Result<ExplorationOutput> {
        let frame = if self.config.reward_frame == RewardFrame::NextObs { input.next_obs } else { input.obs };
        let x = self.input_of(frame, input.channels_per_frame)?;
        let [batch, _, _, _] = x.dims();
        let x = self.normalise(x);
        let targets = self.target_outputs(&x);
        let predicted = self.predictor.forward(Tensor::from_inner(x));

        // The bonus, without gradient, normalised by the running std of bonuses.
        let bonus = drnd_bonus(predicted.clone().detach().inner(), targets.clone(), self.config.alpha);
        let bonus_host: Vec<f32> = bonus.clone().into_data().try_to_vec().expect("f32 bonus");
        let bonus_f64: Vec<f64> = bonus_host.iter().map(|b| f64::from(*b)).collect();
        self.reward_rms.update(&bonus_f64);
        let scale = self.config.coef / (self.reward_rms.var.sqrt() + STD_EPS);
        let reward = bonus.clone().mul_scalar(scale);

        // The predictor's loss: each sample against one random target, on a random fraction.
        let d = self.config.output_dim;
        let n = self.config.num_targets;
        let mut one_hot = vec![0.0f32; n * batch];
        let mut keep = vec![0.0f32; batch];
        for b in 0..batch {
            let target = self.rng.random_range(0..n);
            one_hot[target * batch + b] = 1.0;
            keep[b] = if self.rng.random::<f64>() < self.config.update_proportion { 1.0 } else { 0.0 };
        }
        let kept = keep.iter().sum::<f32>().max(1.0);
        let one_hot = Tensor::<3>::from_data(TensorData::new(one_hot, [n, batch, 1]), &self.device);
        let chosen = targets.mul(one_hot).sum_dim(0).reshape([batch, d]);
        let keep = Tensor::<1>::from_data(TensorData::new(keep, [batch]), &self.train_device);
        let per_sample = predicted.sub(Tensor::from_inner(chosen)).square().mean_dim(1).reshape([batch]);
        let loss = per_sample.mul(keep).sum().div_scalar(f64::from(kept));

        Ok(ExplorationOutput::reward("reward", reward)
            .with_metric("bonus", bonus.mean())
            .with_metric("predictor_loss", loss.clone().detach().inner())
            .with_auxiliary_loss(loss))
    }

    fn apply_gradients(&mut self, grads: &mut Gradients) -> Result<()> {
        let mut params = GradientsParams::from_module(grads, &self.predictor);
        let predictor = self.predictor.clone();
        self.predictor = self.adam.step("drnd/predictor", predictor, &mut params);
        Ok(())
    }

    fn save_state(&self, record: &mut StateRecord) -> Result<()> {
        for (i, target) in self.targets.iter().enumerate() {
            record.put_module(&format!("drnd.target{i}"), target);
        }
        record.put_module("drnd.predictor", &self.predictor);
        record.put_adam("drnd.adam", &self.adam);
        record.put_tensor("drnd.obs_mean", self.obs_mean.clone());
        record.put_tensor("drnd.obs_var", self.obs_var.clone());
        record.put_value("drnd.obs_count", &self.obs_count);
        record.put_value("drnd.reward_rms", &self.reward_rms);
        record.put_value("drnd.rng", &RngState::of(&self.rng));
        Ok(())
    }

    fn load_state(&mut self, record: &mut StateRecord) -> Result<()> {
        let targets = std::mem::take(&mut self.targets);
        for (i, target) in targets.into_iter().enumerate() {
            self.targets.push(record.take_module(&format!("drnd.target{i}"), target)?);
        }
        self.predictor = record.take_module("drnd.predictor", self.predictor.clone())?;
        record.take_adam("drnd.adam", &mut self.adam, &self.device)?;
        self.obs_mean = record.take_tensor("drnd.obs_mean", &self.device)?;
        self.obs_var = record.take_tensor("drnd.obs_var", &self.device)?;
        self.obs_count = record.take_value("drnd.obs_count")?;
        self.reward_rms = record.take_value("drnd.reward_rms")?;
        let rng: RngState = record.take_value("drnd.rng")?;
        self.rng = rng.restore().map_err(|reason| Error::checkpoint("drnd.rng", reason))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bonus_matches_a_hand_computation() {
        let device = Device::flex();
        // N = 2 targets, B = 1, d = 2.
        let targets = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, -2.0], [2, 1, 2]), &device);
        let predicted = Tensor::<2>::from_data(TensorData::new(vec![0.5f32, 1.0], [1, 2]), &device);
        // mu = [2, 0], B2 = [(1 + 9) / 2, (4 + 4) / 2] = [5, 4], var = [1, 4].
        // b1 = (0.5 - 2)^2 + (1 - 0)^2 = 3.25.
        // ratios: |0.25 - 4| / 1 = 3.75 -> clip 1; |1 - 0| / 4 = 0.25 -> sqrt 0.5.
        // b2 = 1 + 0.5 = 1.5; bonus = 0.95 * 3.25 + 0.05 * 1.5 = 3.1625.
        let bonus = drnd_bonus(predicted, targets, 0.95).into_data().try_to_vec::<f32>().unwrap();
        assert!((bonus[0] - 3.1625).abs() < 1e-5, "{bonus:?}");
    }

    fn tiny(seed: u64) -> Drnd {
        let config = DrndConfig { num_targets: 3, output_dim: 4, ..DrndConfig::default() };
        Drnd::new(&config, 6, 3, 36, &Device::flex(), crate::rng::stream(seed, 0)).unwrap()
    }

    /// The bonus of a tiny DRND (3 targets, d = 4, 36x36 input) computed by hand from its
    /// networks' outputs, against what `evaluate` reports, and the reward's normalisation.
    #[test]
    fn tiny_net_bonus_by_hand() {
        let device = Device::flex();
        let (b, n, d) = (2usize, 3usize, 4usize);
        let pixels: Vec<f32> = (0..b * 6 * 36 * 36).map(|i| ((i * 7919) % 256) as f32).collect();
        let obs = Tensor::<4>::from_data(TensorData::new(pixels, [b, 6, 36, 36]), &device);

        let mut by_hand = tiny(5);
        let x = by_hand.normalise(obs.clone().narrow(1, 3, 3));
        let targets: Vec<f32> = by_hand.target_outputs(&x).into_data().try_to_vec().unwrap();
        let predicted: Vec<f32> = by_hand.predictor.forward(Tensor::from_inner(x)).inner().into_data().try_to_vec().unwrap();
        let alpha = 0.95f64;
        let mut bonuses = Vec::new();
        for s in 0..b {
            let mut bonus = 0.0;
            for j in 0..d {
                let g: Vec<f64> = (0..n).map(|t| f64::from(targets[(t * b + s) * d + j])).collect();
                let mu = g.iter().sum::<f64>() / n as f64;
                let b2 = g.iter().map(|v| v * v).sum::<f64>() / n as f64;
                let f = f64::from(predicted[s * d + j]);
                bonus += alpha * (f - mu).powi(2) + (1.0 - alpha) * ((f * f - mu * mu).abs() / (b2 - mu * mu)).clamp(1e-6, 1.0).sqrt();
            }
            bonuses.push(bonus);
        }

        let mut drnd = tiny(5);
        let batch = cde_core::Batch::default();
        let features = Tensor::<2>::zeros([b, 1], &device);
        let train_device = device.clone().autodiff();
        let input = ExplorationInput {
            batch: &batch,
            step: 0,
            obs: &obs,
            next_obs: &obs,
            channels_per_frame: 3,
            features: &features,
            reconstruction: None,
            device: &device,
            train_device: &train_device,
            reward_at_update: true,
        };
        let out = drnd.evaluate(&input).unwrap();
        let metric = |name: &str| {
            let (_, t) = out.metrics.iter().find(|(n, _)| n == name).unwrap();
            f64::from(t.clone().into_scalar::<f32>())
        };
        let mean_bonus = bonuses.iter().sum::<f64>() / b as f64;
        assert!((metric("bonus") - mean_bonus).abs() < 1e-4 * mean_bonus.max(1.0), "{} vs {mean_bonus}", metric("bonus"));
        let mut rms = ScalarRms::new();
        rms.update(&bonuses);
        let reward: Vec<f32> = out.intrinsic_reward.unwrap().into_data().try_to_vec().unwrap();
        for (r, bonus) in reward.iter().zip(&bonuses) {
            let expected = bonus / (rms.var.sqrt() + STD_EPS);
            assert!((f64::from(*r) - expected).abs() < 1e-3 * expected.max(1.0), "{r} vs {expected}");
        }
        assert!(out.auxiliary_loss.is_some());
    }

    #[test]
    fn rms_follows_urlb() {
        let mut rms = ScalarRms::new();
        rms.update(&[1.0, 3.0]);
        // delta = 2, total = 2.0001: mean = 2 * 2 / 2.0001.
        let total = 2.0 + RMS_EPS_COUNT;
        assert!((rms.mean - 4.0 / total).abs() < 1e-12);
        let var = (RMS_EPS_COUNT + 1.0 * 2.0 + 4.0 * RMS_EPS_COUNT * 2.0 / total) / total;
        assert!((rms.var - var).abs() < 1e-12);
    }
}
