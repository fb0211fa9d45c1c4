//! DrQ-v2's networks and losses, in the order of `facebookresearch/drqv2:drqv2.py`: `Encoder`,
//! `Actor`, `Critic`, then the truncated-normal sample (`utils.py` `TruncatedNormal`), the TD target
//! and the two losses (`update_critic`, `update_actor`). The update itself, which the CDE variants
//! extend, is [`crate::Agent::update`]. The random shift is applied by the replay buffer when it samples
//! (cde-core), so frames reach the agent already augmented.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Device, Tensor};
use burn::tensor::activation::relu;

use crate::init::{LayerInit, RELU_GAIN};

/// Sizes of the [`Encoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderConfig {
    /// Input channels (9 for RGB with 3 stacked frames, 12 for RGBM).
    pub input_channels: usize,
    /// Channels of every conv (32).
    pub num_filters: usize,
}

impl EncoderConfig {
    /// Conv(C_in -> F, 3x3, stride 2), then three Conv(F -> F, 3x3), ReLU after each; orthogonal
    /// init with gain sqrt(2).
    pub(crate) fn init(&self, init: &mut LayerInit) -> Encoder {
        let mut convs = vec![init.conv2d(self.input_channels, self.num_filters, 3, 2, RELU_GAIN)];
        for _ in 0..3 {
            convs.push(init.conv2d(self.num_filters, self.num_filters, 3, 1, RELU_GAIN));
        }
        Encoder { convs }
    }
}

/// The conv encoder shared by actor and critic; only the critic's loss (plus CDE's
/// reconstruction loss) trains it.
#[derive(Module, Debug)]
pub struct Encoder {
    pub(crate) convs: Vec<Conv2d>,
}

/// Pixels `0..=255` become `x / PIXEL_SCALE - PIXEL_SHIFT` (DrQ-v2's `obs / 255.0 - 0.5`).
const PIXEL_SCALE: f64 = 255.0;
const PIXEL_SHIFT: f64 = 0.5;

impl Encoder {
    /// A freshly initialised encoder on `device` (add autodiff to the device to train it), its
    /// weights drawn from `seed`: what the benchmarks time.
    pub fn new(config: EncoderConfig, device: &Device, seed: u64) -> Encoder {
        let mut rng = crate::rng::stream(seed, crate::rng::streams::INIT);
        config.init(&mut LayerInit { rng: &mut rng, device })
    }

    /// Raw pixels to features; the only place pixels are normalised (`x / 255 - 0.5`, by
    /// [`Encoder::normalise`] or its in-place twin on the flex path).
    ///
    /// # Shapes
    /// - `obs`: `[B, C_in, H, W]`, values 0..=255
    /// - output: `[B, F * S * S]` (39200 at 84x84), flattened channel-major like PyTorch's view
    ///
    /// Training uses [`Encoder::forward_taped`] and [`Encoder::backward`] instead (the same
    /// function with a faster hand-written gradient, see `encoder_grad.rs`); this one is
    /// differentiable by Burn's autodiff and is what acting and the tests use. An encoder without
    /// autodiff on the flex device (`encoder.valid()`, the acting copy) runs the CPU kernels of
    /// `cpu_conv` instead of Burn's conv: the same function, several times faster.
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        if let Some(features) = self.forward_cpu_inference(&obs) {
            return features;
        }
        let mut x = Encoder::normalise(obs);
        for conv in &self.convs {
            x = relu(conv.forward(x));
        }
        let [batch, channels, height, width] = x.dims();
        x.reshape([batch, channels * height * width])
    }

    pub(crate) fn normalise(obs: Tensor<4>) -> Tensor<4> {
        obs.div_scalar(PIXEL_SCALE).sub_scalar(PIXEL_SHIFT)
    }

    /// [`Encoder::normalise`] in place on plain floats (the flex path, `encoder_grad.rs`): the same
    /// f32 operations in the same order.
    pub(crate) fn normalise_in_place(pixels: &mut [f32]) {
        let (scale, shift) = (PIXEL_SCALE as f32, PIXEL_SHIFT as f32);
        pixels.iter_mut().for_each(|v| *v = *v / scale - shift);
    }
}

/// Linear -> LayerNorm -> tanh: the actor's and critic's own trunks (and CDE's `trunk` head).
#[derive(Module, Debug)]
pub struct Trunk {
    linear: Linear,
    norm: LayerNorm,
}

impl Trunk {
    pub(crate) fn init(init: &mut LayerInit, d_in: usize, d_out: usize) -> Trunk {
        Trunk { linear: init.linear(d_in, d_out, 1.0), norm: init.layer_norm(d_out) }
    }

    /// # Shapes
    /// - `h`: `[B, d_in]` -> `[B, d_out]`
    pub fn forward(&self, h: Tensor<2>) -> Tensor<2> {
        self.norm.forward(self.linear.forward(h)).tanh()
    }
}

/// Linear -> ReLU -> Linear -> ReLU -> Linear: the policy and Q heads.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    pub(crate) fn init(init: &mut LayerInit, d_in: usize, hidden: usize, d_out: usize) -> Mlp {
        Mlp {
            layers: vec![
                init.linear(d_in, hidden, 1.0),
                init.linear(hidden, hidden, 1.0),
                init.linear(hidden, d_out, 1.0),
            ],
        }
    }

    /// # Shapes
    /// - `x`: `[B, d_in]` -> `[B, d_out]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}

/// What the actor and critic read: the encoder's output and, in the CDE variants, the gated
/// concept embedding c.
#[derive(Clone, Debug)]
pub struct Features {
    /// Encoder output `[B, repr_dim]`.
    pub repr: Tensor<2>,
    /// Concept embedding `[B, C * m]` (CDE variants only).
    pub concept: Option<Tensor<2>>,
}

impl Features {
    /// The same features cut from the graph (the actor's update trains only the actor).
    pub fn detach(&self) -> Features {
        Features { repr: self.repr.clone().detach(), concept: self.concept.clone().map(Tensor::detach) }
    }
}

/// The head input: `trunk(repr)` (DrQ-v2), `c` (CDE), or both concatenated.
fn head_input(trunk: &Option<Trunk>, features: &Features) -> Tensor<2> {
    match (trunk, &features.concept) {
        (Some(trunk), None) => trunk.forward(features.repr.clone()),
        (None, Some(concept)) => concept.clone(),
        (Some(trunk), Some(concept)) => {
            Tensor::cat(vec![trunk.forward(features.repr.clone()), concept.clone()], 1)
        }
        (None, None) => panic!("a network without a trunk needs the concept embedding"),
    }
}

/// Sizes of the [`Actor`] and [`Critic`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeadConfig {
    /// Width of the encoder output.
    pub repr_dim: usize,
    /// Width of the trunk output (`feature_dim`), or `None` when the network reads only c.
    pub trunk_dim: Option<usize>,
    /// Width of the concept embedding c, or 0 without one.
    pub concept_dim: usize,
    /// Width of the hidden layers (`hidden_dim`).
    pub hidden_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
}

impl HeadConfig {
    fn input_dim(&self) -> usize {
        self.trunk_dim.unwrap_or(0) + self.concept_dim
    }

    fn trunk(&self, init: &mut LayerInit) -> Option<Trunk> {
        self.trunk_dim.map(|d| Trunk::init(init, self.repr_dim, d))
    }

    pub(crate) fn init_actor(&self, init: &mut LayerInit) -> Actor {
        let trunk = self.trunk(init);
        let policy = Mlp::init(init, self.input_dim(), self.hidden_dim, self.action_dim);
        Actor { trunk, policy }
    }

    pub(crate) fn init_critic(&self, init: &mut LayerInit) -> Critic {
        let trunk = self.trunk(init);
        let q1 = Mlp::init(init, self.input_dim() + self.action_dim, self.hidden_dim, 1);
        let q2 = Mlp::init(init, self.input_dim() + self.action_dim, self.hidden_dim, 1);
        Critic { trunk, q1, q2 }
    }
}

/// The deterministic part of the policy: mu = tanh(policy(trunk(h))); the std comes from the
/// schedule.
#[derive(Module, Debug)]
pub struct Actor {
    trunk: Option<Trunk>,
    policy: Mlp,
}

impl Actor {
    /// # Shapes
    /// - output: `[B, A]`, in (-1, 1)
    pub fn forward(&self, features: &Features) -> Tensor<2> {
        self.policy.forward(head_input(&self.trunk, features)).tanh()
    }
}

/// Double Q with its own trunk.
#[derive(Module, Debug)]
pub struct Critic {
    trunk: Option<Trunk>,
    q1: Mlp,
    q2: Mlp,
}

impl Critic {
    /// # Shapes
    /// - `action`: `[B, A]`
    /// - output: `(Q1, Q2)`, each `[B, 1]`
    pub fn forward(&self, features: &Features, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let input = Tensor::cat(vec![head_input(&self.trunk, features), action], 1);
        (self.q1.forward(input.clone()), self.q2.forward(input))
    }
}

/// The clamp bound of DrQ-v2's `TruncatedNormal` (eps = 1e-6).
pub const ACTION_BOUND: f64 = 1.0 - 1e-6;

/// `TruncatedNormal(mu, std).sample(clip)` of `drqv2:utils.py`: the noise `std * n` (n standard
/// normal, given so the caller controls the random stream) is clamped to [-clip, clip] when a clip
/// is given, added to mu, and the sum clamped to (-1, 1) with a straight-through gradient, so
/// d(action)/d(mu) = 1 everywhere.
///
/// # Shapes
/// - `mu`, `standard_normal`, output: `[B, A]`
pub fn sample_action(mu: Tensor<2>, std: f64, clip: Option<f64>, standard_normal: Tensor<2>) -> Tensor<2> {
    let mut noise = standard_normal.mul_scalar(std);
    if let Some(clip) = clip {
        noise = noise.clamp(-clip, clip);
    }
    let x = mu.add(noise);
    let clamped = x.clone().clamp(-ACTION_BOUND, ACTION_BOUND);
    x.clone() - x.detach() + clamped.detach()
}

/// The critic's regression target `y = r + discount * min(Q1', Q2')`, with `r` the n-step return
/// (plus intrinsic rewards) and `discount` the product of γ and the per-step discounts, both as
/// the replay computes them (drqv2 `replay_buffer.py`).
///
/// # Shapes
/// - all inputs and the output: `[B, 1]`
pub fn td_target(reward: Tensor<2>, discount: Tensor<2>, target_q1: Tensor<2>, target_q2: Tensor<2>) -> Tensor<2> {
    reward.add(discount.mul(target_q1.min_pair(target_q2)))
}

/// `F.mse_loss(Q1, y) + F.mse_loss(Q2, y)`, each a batch mean.
///
/// # Shapes
/// - inputs `[B, 1]`, output `[1]`
pub fn critic_loss(q1: Tensor<2>, q2: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let l1 = q1.sub(target.clone()).square().mean();
    let l2 = q2.sub(target).square().mean();
    l1.add(l2)
}

/// `-mean(min(Q1, Q2))` of the actor's sampled actions.
///
/// # Shapes
/// - inputs `[B, 1]`, output `[1]`
pub fn actor_loss(q1: Tensor<2>, q2: Tensor<2>) -> Tensor<1> {
    q1.min_pair(q2).mean().neg()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::values;
    use burn::tensor::{Device, TensorData};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(values, [rows, cols]), device)
    }


    #[test]
    fn full_size_encoder_and_heads_have_drqv2_shapes() {
        let device = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut init = LayerInit { rng: &mut rng, device: &device };
        let encoder = EncoderConfig { input_channels: 9, num_filters: 32 }.init(&mut init);
        let obs = Tensor::<4>::zeros([2, 9, 84, 84], &device);
        let repr = encoder.forward(obs);
        assert_eq!(repr.dims(), [2, 39200]);
        let heads = HeadConfig { repr_dim: 39200, trunk_dim: Some(50), concept_dim: 0, hidden_dim: 1024, action_dim: 4 };
        let actor = heads.init_actor(&mut init);
        let critic = heads.init_critic(&mut init);
        let features = Features { repr, concept: None };
        let mu = actor.forward(&features);
        assert_eq!(mu.dims(), [2, 4]);
        let (q1, q2) = critic.forward(&features, mu);
        assert_eq!((q1.dims(), q2.dims()), ([2, 1], [2, 1]));
        // 4 convs (w, b) + Linear/LayerNorm trunk + three Linear layers.
        assert_eq!(encoder.num_params(), 9 * 32 * 9 + 32 + 3 * (32 * 32 * 9 + 32));
        assert_eq!(actor.num_params(), 39200 * 50 + 50 + 2 * 50 + 50 * 1024 + 1024 + 1024 * 1024 + 1024 + 1024 * 4 + 4);
    }

    #[test]
    fn sample_clamps_and_passes_gradient_straight_through() {
        let device = Device::flex().autodiff();
        let mu = tensor2(vec![0.9, -0.95, 0.0, 0.5], 2, 2, &device).require_grad();
        let noise = tensor2(vec![3.0, -3.0, 0.1, -10.0], 2, 2, &device);
        // std 1, clip 0.3: noise -> [0.3, -0.3, 0.1, -0.3]; x = [1.2, -1.25, 0.1, 0.2].
        let action = sample_action(mu.clone(), 1.0, Some(0.3), noise.clone());
        let got = values(action.clone().inner());
        let expected = [ACTION_BOUND as f32, -ACTION_BOUND as f32, 0.1, 0.2];
        for (g, e) in got.iter().zip(expected) {
            assert!((g - e).abs() < 1e-6, "{got:?}");
        }
        let grads = action.sum().backward();
        assert_eq!(values(mu.grad(&grads).unwrap()), vec![1.0; 4]);
        // Without a clip, the noise is used as drawn.
        let unclipped = values(sample_action(mu.inner(), 0.01, None, noise.inner()));
        assert!((unclipped[2] - 0.001).abs() < 1e-7 && (unclipped[3] - 0.4).abs() < 1e-6);
    }

    #[test]
    fn td_target_uses_the_smaller_target_q() {
        let device = Device::flex();
        // A 3-step sample with gamma 0.99 and rewards 1, 0, 2: the replay gives
        // R = 1 + 0.99 * 0 + 0.99^2 * 2 and D = 0.99^3 (drqv2 `replay_buffer.py`).
        let gamma = 0.99f64;
        let reward = 1.0 + gamma * 0.0 + gamma * gamma * 2.0;
        let discount = gamma.powi(3);
        let column = |v: f64| tensor2(vec![v as f32, v as f32], 2, 1, &device);
        let q1 = tensor2(vec![5.0, -1.0], 2, 1, &device);
        let q2 = tensor2(vec![4.0, 3.0], 2, 1, &device);
        let y = values(td_target(column(reward), column(discount), q1, q2));
        let by_hand = [reward + discount * 4.0, reward - discount];
        for (g, e) in y.iter().zip(by_hand) {
            assert!((f64::from(*g) - e).abs() < 1e-5, "{y:?} vs {by_hand:?}");
        }
        // A terminal inside the window makes D = 0: the target is the return alone.
        let y = values(td_target(column(reward), column(0.0), column(9.0), column(9.0)));
        assert!((f64::from(y[0]) - reward).abs() < 1e-6);
    }

    #[test]
    fn losses_and_logged_statistics() {
        let device = Device::flex();
        let q1 = tensor2(vec![1.0, 3.0], 2, 1, &device);
        let q2 = tensor2(vec![2.0, 2.0], 2, 1, &device);
        let y = tensor2(vec![1.0, 1.0], 2, 1, &device);
        // MSE(Q1) = (0 + 4) / 2 = 2, MSE(Q2) = (1 + 1) / 2 = 1.
        assert_eq!(values(critic_loss(q1.clone(), q2.clone(), y)), vec![3.0]);
        // min = [1, 2], loss = -1.5.
        assert_eq!(values(actor_loss(q1, q2)), vec![-1.5]);
    }
}
