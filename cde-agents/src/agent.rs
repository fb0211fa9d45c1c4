//! The agent: DrQ-v2 (`act`, `update_critic`, `update_actor`, `update`) with the CDE concept model
//! and the exploration methods plugged in where the paper puts them. Elsewhere: the concept
//! model's terms and the gate (`concept.rs`), CDE's loss (`cde::cde_loss`), the exploration loop
//! (`exploration/mod.rs`), the input checks (`checks.rs`), checkpoints (`checkpoint.rs`).

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use cde_core::{Batch, Mask, Schedule};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::adam::{Adam, AdamConfig};
use crate::cde::{self, ConceptEmbeddings, ConceptHeadConfig, MaskDecoderConfig};
use crate::checks::{check_acting_inputs, check_batch, check_observations};
use crate::concept::{ConceptModel, Gate, Reconstruction};
use crate::encoder_grad::EncoderTape;
use crate::config::{AgentConfig, BeforeFirstUpdate, ConceptInput, GateSource, IntrinsicTiming, encoder_sizes};
use crate::drqv2::{self, Actor, Critic, Encoder, EncoderConfig, Features, HeadConfig};
use crate::error::{Error, Result};
use crate::exploration::{
    self, CollectionInput, Drnd, Exploration, ExplorationInput, PixelReward, ReconstructionLoss, ReconstructionReward,
};
use crate::init::LayerInit;
use crate::metrics::{Metrics, names};
use crate::params::{non_finite, soft_update};
use crate::rng::{stream, streams};

/// The last inference forward pass of the encoder (and concept head), kept so that acting on the
/// observation whose collection-time reward was just computed encodes it once: Algorithm 1
/// encodes o_{t+1} for the reward, and the policy acts on the same o_{t+1}. Valid while no
/// update has changed the networks.
struct Encoded {
    num_updates: u64,
    /// The observation bytes and, for RGBM, the mask bytes it was computed from.
    obs: Vec<u8>,
    masks: Vec<u8>,
    /// The network input `[N, C_in, H, W]`.
    input: Tensor<4>,
    repr: Tensor<2>,
    embeddings: Option<ConceptEmbeddings>,
}

/// A DrQ-v2 agent, with the CDE concept head, the RGBM input and the exploration methods its
/// [`crate::Method`] names. One code path for every device.
///
/// ```no_run
/// use cde_agents::{Agent, AgentConfig, DeviceKind, GateSource, Method, burn_device};
///
/// let mut config = AgentConfig::for_method(Method::Cde);
/// let mut agent = Agent::new(config.clone(), &burn_device(DeviceKind::Flex)?, 7)?;
/// let frames = vec![0u8; 9 * 84 * 84]; // [3K, H, W], oldest frame first
/// let masks = vec![0u8; 3 * 84 * 84]; // [K, C, H, W], needed while training (gate_source_train = given)
/// let action = agent.act(&frames, Some(&masks), None, 0, false)?;
/// assert_eq!(action.len(), 4);
/// // Deployment: p from the predicted mask, no mask source.
/// let action = agent.act(&frames, None, None, 0, true)?;
/// // Noisy masks with the gate on the ground truth: the clean pixel count of each concept.
/// config.cde.gate_source_train = GateSource::Clean;
/// let mut agent = Agent::new(config, &burn_device(DeviceKind::Flex)?, 7)?;
/// let action = agent.act(&frames, None, Some(&[0]), 0, false)?;
/// # Ok::<(), cde_agents::Error>(())
/// ```
pub struct Agent {
    pub(crate) config: AgentConfig,
    schedule: Schedule,
    pub(crate) seed: u64,
    /// Where inference and the target critic run (no autodiff).
    pub(crate) device: Device,
    /// The same device with autodiff, where the trained networks live.
    train_device: Device,
    pub(crate) encoder: Encoder,
    pub(crate) concept: Option<ConceptModel>,
    pub(crate) actor: Actor,
    pub(crate) critic: Critic,
    pub(crate) critic_target: Critic,
    /// Encoder and concept head (DrQ-v2's `encoder_opt`).
    pub(crate) encoder_opt: Adam,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    /// The mask decoder's own optimizer.
    pub(crate) decoder_opt: Adam,
    pub(crate) explorations: Vec<Box<dyn Exploration>>,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) num_updates: u64,
    encoded: Option<Encoded>,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("method", &self.config.method)
            .field("device", &self.device)
            .field("explorations", &self.exploration_names())
            .field("num_updates", &self.num_updates)
            .finish()
    }
}

pub(crate) fn upload<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn to_f32(bytes: &[u8]) -> Vec<f32> {
    bytes.iter().map(|&b| f32::from(b)).collect()
}

/// Pixel counts of every `(sample, concept)` plane of `[N, C, H, W]` masks.
fn plane_counts(masks: &[u8], plane: usize) -> Vec<u32> {
    masks.chunks(plane).map(|p| p.iter().filter(|&&m| m != 0).count() as u32).collect()
}

/// The masks of the newest frame of `[N, K, C, H, W]` masks: `[N, C, H, W]`.
fn newest_frame_masks(masks: &[u8], count: usize, frame_stack: usize, per_frame: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(count * per_frame);
    for sample in masks.chunks_exact(frame_stack * per_frame).take(count) {
        out.extend_from_slice(&sample[(frame_stack - 1) * per_frame..]);
    }
    out
}

/// The networks acting needs, drawn in the order [`Agent::new`] draws them (encoder, concept head,
/// mask decoder, actor; the critic comes next), with the sizes the critic shares. The one place
/// they are built, for the agent and for [`crate::Policy`].
pub(crate) struct ActingNetworks {
    pub(crate) encoder: Encoder,
    pub(crate) concept: Option<ConceptModel>,
    pub(crate) actor: Actor,
    pub(crate) heads: HeadConfig,
}

impl ActingNetworks {
    /// The networks of a validated `config`, drawn from `init` on its device.
    pub(crate) fn init(config: &AgentConfig, init: &mut LayerInit) -> ActingNetworks {
        let components = config.method.components();
        let sizes = encoder_sizes(config.image_size).expect("validated image size");
        let repr_dim = config.repr_dim();
        let encoder =
            EncoderConfig { input_channels: config.input_channels(), num_filters: config.num_filters }.init(init);
        let concept = components.positive_embedding.then(|| {
            let head = ConceptHeadConfig {
                repr_dim,
                num_concepts: config.num_concepts,
                embedding_dim: config.cde.embedding_dim,
                negative_embedding: components.negative_embedding,
                kind: config.cde.head,
                trunk_dim: config.feature_dim,
            }
            .init(init);
            let decoder = MaskDecoderConfig {
                embedding_dim: config.cde.embedding_dim,
                num_filters: config.num_filters,
                encoder_sizes: sizes,
            }
            .init(init);
            ConceptModel { head, decoder }
        });
        let (trunk_dim, concept_dim) = match (components.positive_embedding, config.cde.input) {
            (false, _) => (Some(config.feature_dim), 0),
            (true, ConceptInput::Concept) => (None, config.concept_dim()),
            (true, ConceptInput::TrunkAndConcept) => (Some(config.feature_dim), config.concept_dim()),
        };
        let heads = HeadConfig {
            repr_dim,
            trunk_dim,
            concept_dim,
            hidden_dim: config.hidden_dim,
            action_dim: config.action_dim,
        };
        let actor = heads.init_actor(init);
        ActingNetworks { encoder, concept, actor, heads }
    }
}

/// The encoder's input for `count` observations: RGB as f32, and for RGBM each frame's masks
/// after its RGB channels, scaled to 0/255 so `/255 - 0.5` treats them like pixels.
pub(crate) fn network_input(config: &AgentConfig, frames: &[u8], masks: Option<&[u8]>, count: usize) -> Vec<f32> {
    if !config.method.components().mask_input {
        return to_f32(frames);
    }
    let masks = masks.expect("RGBM input needs masks (checked by the caller)");
    let plane = config.image_size * config.image_size;
    let (k, c) = (config.frame_stack, config.num_concepts);
    let mut out = Vec::with_capacity(count * k * (3 + c) * plane);
    for n in 0..count {
        for f in 0..k {
            let rgb = &frames[(n * 3 * k + 3 * f) * plane..(n * 3 * k + 3 * f + 3) * plane];
            out.extend(rgb.iter().map(|&b| f32::from(b)));
            let m = &masks[(n * k + f) * c * plane..((n * k + f) * c + c) * plane];
            out.extend(m.iter().map(|&b| if b != 0 { 255.0 } else { 0.0 }));
        }
    }
    out
}

/// The pixel counts `[N, C]` the gate reads when acting with `source = given`: of the newest
/// frame's masks in `masks` (`[N, K, C, H, W]`); empty for every other source.
pub(crate) fn acting_given_counts(config: &AgentConfig, source: Option<GateSource>, masks: Option<&[u8]>, count: usize) -> Vec<u32> {
    let plane = config.image_size * config.image_size;
    match (source, masks) {
        (Some(GateSource::Given), Some(m)) => {
            plane_counts(&newest_frame_masks(m, count, config.frame_stack, config.num_concepts * plane), plane)
        }
        _ => Vec::new(),
    }
}

impl Agent {
    /// Builds the agent `config` describes on `device` (flex or wgpu; autodiff is added where it
    /// trains), with every network drawn from `seed`.
    ///
    /// # Errors
    /// An invalid config (the error names the field).
    pub fn new(config: AgentConfig, device: &Device, seed: u64) -> Result<Agent> {
        Agent::with_explorations(config, device, seed, Vec::new())
    }

    /// [`Agent::new`] plus exploration methods defined outside this crate, run after the
    /// method's own ones (see `xtask/examples/train_rnd.rs`).
    ///
    /// # Errors
    /// An invalid config, or two exploration methods with the same name.
    pub fn with_explorations(
        config: AgentConfig,
        device: &Device,
        seed: u64,
        extra: Vec<Box<dyn Exploration>>,
    ) -> Result<Agent> {
        config.validate()?;
        let schedule = config.schedule()?;
        let device = device.clone().without_autodiff();
        let train_device = device.clone().autodiff();
        let components = config.method.components();

        let mut init_rng = stream(seed, streams::INIT);
        let mut init = LayerInit { rng: &mut init_rng, device: &train_device };
        let ActingNetworks { encoder, concept, actor, heads } = ActingNetworks::init(&config, &mut init);
        let critic = heads.init_critic(&mut init);
        // DrQ-v2: `critic_target.load_state_dict(critic.state_dict())`.
        let critic_target = critic.valid().fork(&device);

        let adam = AdamConfig::new(config.lr, config.adam_eps);
        let mut explorations: Vec<Box<dyn Exploration>> = Vec::new();
        if components.reconstruction_reward {
            explorations.push(Box::new(ReconstructionReward::new(config.cde.gamma, config.cde.reward_frame)));
        }
        if components.pixel_reward {
            explorations.push(Box::new(PixelReward::new(config.pixel_reward.coef, config.pixel_reward.frame)));
        }
        if components.drnd {
            let rng = stream(seed, streams::EXPLORATION + explorations.len() as u64);
            explorations.push(Box::new(Drnd::new(
                &config.drnd,
                config.input_channels(),
                config.channels_per_frame(),
                config.image_size,
                &device,
                rng,
            )?));
        }
        explorations.extend(extra);
        for (i, e) in explorations.iter().enumerate() {
            if explorations[..i].iter().any(|other| other.name() == e.name()) {
                return Err(Error::Exploration {
                    name: e.name().to_owned(),
                    message: "two exploration methods share this name; names key metrics and checkpoints".to_owned(),
                });
            }
        }
        tracing::debug!(
            method = %config.method,
            explorations = ?explorations.iter().map(|e| e.describe()).collect::<Vec<_>>(),
            "agent built"
        );
        Ok(Agent {
            schedule,
            seed,
            encoder,
            concept,
            actor,
            critic,
            critic_target,
            encoder_opt: Adam::new(adam),
            actor_opt: Adam::new(adam),
            critic_opt: Adam::new(adam),
            decoder_opt: Adam::new(adam),
            explorations,
            rng: stream(seed, streams::NOISE),
            num_updates: 0,
            encoded: None,
            device,
            train_device,
            config,
        })
    }

    /// The config the agent was built from.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// The device the networks live on (without autodiff).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Gradient updates done so far.
    pub fn num_updates(&self) -> u64 {
        self.num_updates
    }

    /// DrQ-v2's `step % update_every_steps == 0`: whether the training loop should sample a batch
    /// and call [`Agent::update`] at agent step `step` (once seeding is over).
    pub fn should_update(&self, step: u64) -> bool {
        step.is_multiple_of(self.config.update_every_steps)
    }

    /// Descriptions of the exploration methods, in the order they run.
    pub fn exploration_names(&self) -> Vec<String> {
        self.explorations.iter().map(|e| e.describe()).collect()
    }

    fn frame_pixels(&self) -> usize {
        self.config.image_size * self.config.image_size
    }

    /// [`network_input`] with this agent's config.
    fn network_input(&self, frames: &[u8], masks: Option<&[u8]>, count: usize) -> Vec<f32> {
        network_input(&self.config, frames, masks, count)
    }

    /// Where the gate p comes from when acting with this `eval_mode` (with `false`, also in
    /// [`Agent::update`]): `cde.gate_source_eval` or `cde.gate_source_train`. `None` for methods
    /// without a concept head, which have no gate.
    pub fn gate_source(&self, eval_mode: bool) -> Option<GateSource> {
        let cde = &self.config.cde;
        self.concept.is_some().then_some(if eval_mode { cde.gate_source_eval } else { cde.gate_source_train })
    }

    /// The encoder's (and concept head's) inference pass on `count` observations, reusing the
    /// last one when it saw the same input with the same networks ([`Encoded`]). `masks` are
    /// the stacked given masks (read only as RGBM's input channels).
    fn encode(&mut self, obs: &[u8], masks: Option<&[u8]>, count: usize) -> &Encoded {
        let masks = if self.config.method.components().mask_input { masks.unwrap_or(&[]) } else { &[] };
        let fresh = self.encoded.as_ref().is_some_and(|e| e.num_updates == self.num_updates && e.obs == obs && e.masks == masks);
        if !fresh {
            let size = self.config.image_size;
            let input = self.network_input(obs, Some(masks), count);
            let input = upload(input, [count, self.config.input_channels(), size, size], &self.device);
            let repr = self.encoder.valid().forward(input.clone());
            let embeddings = self.concept.as_ref().map(|model| model.head.valid().forward(repr.clone()));
            self.encoded = Some(Encoded {
                num_updates: self.num_updates,
                obs: obs.to_vec(),
                masks: masks.to_vec(),
                input,
                repr,
                embeddings,
            });
        }
        self.encoded.as_ref().expect("just filled")
    }

    /// The policy's features of `count` observations, without gradient.
    fn infer_features(&mut self, obs: &[u8], masks: Option<&[u8]>, count: usize, gate: Gate<'_>) -> Features {
        let Encoded { repr, embeddings, .. } = self.encode(obs, masks, count);
        let (repr, embeddings) = (repr.clone(), embeddings.clone());
        let concept =
            self.concept.as_ref().zip(embeddings).map(|(model, embeddings)| model.concept(&embeddings, gate, &self.config.cde, &self.device));
        Features { repr, concept }
    }

    fn standard_normal(&mut self, count: usize) -> Vec<f32> {
        (0..count).map(|_| self.rng.sample::<f32, _>(StandardNormal)).collect()
    }

    /// One action for one observation: `obs` is `[3K, H, W]` (oldest frame first), `masks` the
    /// given masks `[K, C, H, W]` when the method needs them (RGBM always; CDE when the gate
    /// source of this mode is `given`), `clean_counts` the pixel count of each concept's
    /// ground-truth mask in the newest frame, `[C]`, when the gate source of this mode is `clean`
    /// ([`Agent::gate_source`] says which). DrQ-v2's `act`: the mean in `eval_mode`, else a
    /// sample with the scheduled std, and uniform actions for the first `num_expl_steps` steps.
    ///
    /// # Errors
    /// Wrong buffer sizes, or masks or clean counts missing where the method needs them.
    pub fn act(
        &mut self,
        obs: &[u8],
        masks: Option<&[u8]>,
        clean_counts: Option<&[u32]>,
        step: u64,
        eval_mode: bool,
    ) -> Result<Vec<f32>> {
        self.act_batch(obs, masks, clean_counts, 1, step, eval_mode)
    }

    /// [`Agent::act`] for `count` observations at once (`[N, 3K, H, W]`, masks `[N, K, C, H, W]`,
    /// clean counts `[N, C]`); returns `[N, A]` row-major.
    ///
    /// # Errors
    /// As [`Agent::act`].
    pub fn act_batch(
        &mut self,
        obs: &[u8],
        masks: Option<&[u8]>,
        clean_counts: Option<&[u32]>,
        count: usize,
        step: u64,
        eval_mode: bool,
    ) -> Result<Vec<f32>> {
        check_observations(&self.config, obs, masks, count)?;
        let source = self.gate_source(eval_mode);
        check_acting_inputs(&self.config, source, masks, clean_counts, count, eval_mode)?;
        let action_dim = self.config.action_dim;
        if !eval_mode && step < self.config.num_expl_steps {
            return Ok((0..count * action_dim).map(|_| self.rng.random_range(-1.0f32..1.0)).collect());
        }
        let given_counts = acting_given_counts(&self.config, source, masks, count);
        let features = self.infer_features(obs, masks, count, Gate::acting(source, &given_counts, clean_counts));
        let mu: Vec<f32> = self.actor.valid().forward(&features).into_data().try_to_vec().expect("f32 actions");
        if eval_mode {
            return Ok(mu);
        }
        let std = self.schedule.value(step) as f32;
        let noise = self.standard_normal(mu.len());
        let bound = drqv2::ACTION_BOUND as f32;
        Ok(mu.iter().zip(noise).map(|(m, n)| (m + std * n).clamp(-bound, bound)).collect())
    }

    /// The intrinsic reward of the transitions that led to `count` new observations o_{t+1}
    /// (paper, Algorithm 1, lines 4-8), summed over the exploration methods that reward at
    /// collection time, `[N]`: call it after every env step and store the result with the
    /// transition ([`cde_core::EpisodeBuilder::push_with_intrinsic`]). The frames are not
    /// augmented and the current networks are used; CDE's reward is γ·clip(BCE(decoder(c+(o_{t+1})),
    /// m_{t+1}), 0, 1) with m_{t+1} the newest frame's given masks. `obs` and `masks` are laid out
    /// as for [`Agent::act_batch`]; the encoder pass is kept, so acting on the same observation
    /// next costs nothing more. Zeros, without any network pass, with `intrinsic_timing =
    /// update` or when no method rewards at collection (RGB).
    ///
    /// # Errors
    /// Wrong buffer sizes, masks missing where a method needs them, a failing method.
    pub fn collection_rewards(&mut self, obs: &[u8], masks: Option<&[u8]>, count: usize, step: u64) -> Result<Vec<f32>> {
        let collect = self.config.intrinsic_timing == IntrinsicTiming::Collect;
        if !collect || !self.explorations.iter().any(|e| e.rewards_at_collection()) {
            return Ok(vec![0.0; count]);
        }
        check_observations(&self.config, obs, masks, count)?;
        if masks.is_none() && self.config.method.uses_masks() {
            return Err(Error::MasksRequired {
                method: self.config.method.to_string(),
                why: "its collection-time intrinsic reward reads the given mask of o_{t+1}",
                fix: "pass the mask source's masks while training (or agent.intrinsic_timing = \"update\")",
            });
        }
        let (size, concepts) = (self.config.image_size, self.config.num_concepts);
        let newest = masks.map_or_else(Vec::new, |m| newest_frame_masks(m, count, self.config.frame_stack, concepts * self.frame_pixels()));
        let Encoded { input, embeddings, .. } = self.encode(obs, masks, count);
        let (input, embeddings) = (input.clone(), embeddings.clone());
        // Algorithm 1: m_pred_{t+1} = MP(c+_{t+1}), L_recons = BCE(m_pred_{t+1}, m_{t+1}).
        let reconstruction = self.concept.as_ref().zip(embeddings).map(|(model, embeddings)| {
            let target = upload(to_f32(&newest), [count, concepts, size, size], &self.device);
            cde::bce_per_sample(model.decoder.valid().forward(embeddings.c_plus), target)
        });
        let collection = CollectionInput {
            step,
            next_obs: &input,
            channels_per_frame: self.config.channels_per_frame(),
            next_masks: &newest,
            num_concepts: if masks.is_some() { concepts } else { 0 },
            reconstruction: reconstruction.as_ref(),
            device: &self.device,
        };
        let rewards = exploration::collection_rewards(&mut self.explorations, &collection, count)?;
        // Computed either way, so the methods' state advances alike; only what is stored differs.
        if self.num_updates == 0 && self.config.intrinsic_before_first_update == BeforeFirstUpdate::Zero {
            return Ok(vec![0.0; count]);
        }
        Ok(rewards)
    }

    /// The decoder's mask probabilities for `count` observations `[N, 3K, H, W]`: `[N, C, H, W]`
    /// (CDE variants), for evaluation overlays.
    ///
    /// # Errors
    /// A method without a concept head, or wrong buffer sizes.
    pub fn predicted_mask_probabilities(&self, obs: &[u8], count: usize) -> Result<Vec<f32>> {
        let model = self.concept.as_ref().ok_or_else(|| Error::NoConceptHead { method: self.config.method.to_string() })?;
        check_observations(&self.config, obs, None, count)?;
        let size = self.config.image_size;
        let obs = upload(to_f32(obs), [count, self.config.input_channels(), size, size], &self.device);
        let repr = self.encoder.valid().forward(obs);
        let embeddings = model.head.valid().forward(repr);
        let logits = model.decoder.valid().forward(embeddings.c_plus);
        Ok(burn::tensor::activation::sigmoid(logits).into_data().try_to_vec().expect("f32 probabilities"))
    }

    /// The predicted masks (probability > `cde.mask_threshold`), one per concept per observation.
    ///
    /// # Errors
    /// As [`Agent::predicted_mask_probabilities`].
    pub fn predicted_masks(&self, obs: &[u8], count: usize) -> Result<Vec<Vec<Mask>>> {
        let probabilities = self.predicted_mask_probabilities(obs, count)?;
        let size = self.config.image_size;
        let threshold = self.config.cde.mask_threshold as f32;
        let plane = self.frame_pixels();
        Ok(probabilities
            .chunks(self.config.num_concepts * plane)
            .map(|sample| {
                sample
                    .chunks(plane)
                    .map(|p| Mask::from_fn(size as u32, size as u32, |x, y| p[y as usize * size + x as usize] > threshold))
                    .collect()
            })
            .collect())
    }

    /// One DrQ-v2 gradient step on `batch` (sampled with the random shift) at agent step `step`:
    /// critic (and, for CDE, concept head, decoder and encoder through α·L_critic + β·L_recons)
    /// on the TD target of the n-step reward `batch.reward + batch.intrinsic_reward` (the latter
    /// stored at collection time, [`Agent::collection_rewards`]) plus the rewards of methods that
    /// reward on batches, then the actor on detached
    /// features, then the target critic's EMA. Call it when [`Agent::should_update`] says so.
    ///
    /// # Errors
    /// A batch that does not match the config, a failing exploration method, or a non-finite loss
    /// (the step has then been applied; lower the learning rate).
    pub fn update(&mut self, batch: &Batch, step: u64) -> Result<Metrics> {
        check_batch(&self.config, self.gate_source(false), batch)?;
        let std = self.schedule.value(step);
        let mut scalars: Vec<(String, Tensor<1>)> = Vec::new();
        let (features, critic_metrics) = self.update_critic(batch, step, std, &mut scalars)?;
        let actor_metrics = self.update_actor(&features, batch.batch_size, std)?;
        // DrQ-v2: `utils.soft_update_params(self.critic, self.critic_target, self.critic_target_tau)`.
        self.critic_target = soft_update(self.critic_target.clone(), &self.critic, self.config.critic_target_tau);
        self.num_updates += 1;

        let mut ordered = critic_metrics;
        ordered.extend(actor_metrics);
        ordered.extend(scalars);
        let (labels, tensors): (Vec<String>, Vec<Tensor<1>>) = ordered.into_iter().unzip();
        let values: Vec<f32> = Tensor::cat(tensors, 0).into_data().try_to_vec().expect("f32 metrics");
        let mut metrics = Metrics::new();
        for (name, value) in labels.into_iter().zip(values) {
            metrics.push(name, f64::from(value));
        }
        metrics.push(names::ACTOR_STDDEV, std);
        for name in [names::CRITIC_LOSS, names::ACTOR_LOSS] {
            let value = metrics.get(name).expect("reported above");
            if !value.is_finite() {
                return Err(non_finite(name, value, self.num_updates - 1));
            }
        }
        Ok(metrics)
    }

    /// DrQ-v2's `update_critic`, with CDE's concept model (c in the features, L_recons in the
    /// loss) and the exploration methods' rewards and losses. Returns the (pre-step) features of
    /// `obs` for the actor and the critic's metrics.
    #[allow(clippy::type_complexity)]
    fn update_critic(
        &mut self,
        batch: &Batch,
        step: u64,
        std: f64,
        scalars: &mut Vec<(String, Tensor<1>)>,
    ) -> Result<(Features, Vec<(String, Tensor<1>)>)> {
        let (b, a, cde) = (batch.batch_size, self.config.action_dim, self.config.cde.clone());
        let obs = self.network_input_tensor(&batch.obs, &batch.obs_masks, b);
        let next_obs = self.network_input_tensor(&batch.next_obs, &batch.next_obs_masks, b);

        // Features of obs. The graph starts at the encoder's output; the encoder's own gradient
        // is computed by hand from this leaf's gradient (encoder_grad.rs: much faster on the CPU).
        let (repr, encoder_tape) = self.encoder.forward_taped(obs.clone());
        let repr = Tensor::from_inner(repr).require_grad();
        let concept = self.concept.as_ref().map(|model| {
            let gate = Gate::training(cde.gate_source_train, &batch.obs_given_counts, &batch.obs_clean_counts);
            model.train_pass(repr.clone(), self.mask_target(&batch.last_obs_masks(), b), gate, &cde, &self.device)
        });
        let features = Features { repr: repr.clone(), concept: concept.as_ref().map(|pass| pass.c.clone()) };

        let (next_features, next_recons) = self.next_features(batch, &next_obs);

        // Intrinsic rewards and auxiliary losses. A method that rewarded at collection time
        // (Algorithm 1) has its reward in the batch's n-step `intrinsic_reward` already.
        let reconstruction =
            concept.as_ref().map(|pass| ReconstructionLoss { obs: pass.reconstruction.per_sample.clone(), next_obs: next_recons });
        let input = ExplorationInput {
            batch,
            step,
            obs: &obs,
            next_obs: &next_obs,
            channels_per_frame: self.config.channels_per_frame(),
            features: &repr,
            reconstruction: reconstruction.as_ref(),
            device: &self.device,
            train_device: &self.train_device,
            reward_at_update: true,
        };
        let collect = self.config.intrinsic_timing == IntrinsicTiming::Collect;
        let stored = upload(batch.intrinsic_reward.clone(), [b], &self.device);
        let explored = exploration::evaluate_at_update(&mut self.explorations, &input, collect, stored)?;
        scalars.extend(explored.metrics);

        // The TD target, without gradient: r + γ^n · min(Q1', Q2') at a' ~ π(next_obs).
        let next_mu = self.actor.valid().forward(&next_features);
        let noise = upload(self.standard_normal(b * a), [b, a], &self.device);
        let next_action = drqv2::sample_action(next_mu, std, Some(self.config.stddev_clip), noise);
        let (target_q1, target_q2) = self.critic_target.forward(&next_features, next_action);
        let extrinsic = upload(batch.reward.clone(), [b, 1], &self.device);
        let reward = extrinsic.clone().add(explored.intrinsic.clone().reshape([b, 1]));
        let discount = upload(batch.discount.clone(), [b, 1], &self.device);
        let target_q = drqv2::td_target(reward, discount, target_q1, target_q2);

        // L_critic; for CDE, L_total = α·L_critic + β·L_recons; plus the methods' auxiliary losses.
        let action = upload(batch.action.clone(), [b, a], &self.train_device);
        let (q1, q2) = self.critic.forward(&features, action);
        let critic_loss = drqv2::critic_loss(q1.clone(), q2.clone(), Tensor::from_inner(target_q.clone()));
        let mut loss = match &concept {
            Some(pass) => cde::cde_loss(cde.alpha, critic_loss.clone(), cde.beta, pass.reconstruction.surrogate.clone()),
            None => critic_loss.clone(),
        };
        // What is reported: L_total with the BCE itself (the surrogate only carries its gradient).
        let mut reported_total = concept.as_ref().map(|pass| {
            cde::cde_loss(cde.alpha, critic_loss.clone().detach().inner(), cde.beta, pass.reconstruction.per_sample.clone().mean())
        });
        for auxiliary in explored.auxiliary {
            reported_total = reported_total.map(|total| total.add(auxiliary.clone().detach().inner()));
            loss = loss.add(auxiliary);
        }

        let plain = |t: Tensor<1>| t.detach().without_autodiff();
        let mut cde_metrics = Vec::new();
        let reconstruction = concept.map(|pass| {
            cde_metrics.push((names::CDE_RECONS_LOSS.to_owned(), plain(pass.reconstruction.per_sample.clone().mean())));
            cde_metrics.extend(reported_total.map(|total| (names::CDE_TOTAL_LOSS.to_owned(), total)));
            cde_metrics.push((names::CDE_VISIBLE_FRACTION.to_owned(), pass.visible));
            pass.reconstruction
        });
        self.step_critic(loss, &repr, encoder_tape, reconstruction)?;

        let mut metrics = vec![
            (names::CRITIC_TARGET_Q.to_owned(), target_q.mean()),
            (names::CRITIC_Q1.to_owned(), plain(q1.mean())),
            (names::CRITIC_Q2.to_owned(), plain(q2.mean())),
            (names::CRITIC_LOSS.to_owned(), plain(critic_loss)),
            (names::BATCH_REWARD.to_owned(), extrinsic.mean()),
        ];
        if !self.explorations.is_empty() {
            metrics.push((names::INTRINSIC_REWARD.to_owned(), explored.intrinsic.mean()));
        }
        metrics.extend(cde_metrics);
        Ok((features, metrics))
    }

    /// The features of an update's `next_obs` (its network input), from the online encoder and
    /// head without gradient, and, when a method asks for it, their per-sample L_recons.
    fn next_features(&self, batch: &Batch, next_obs: &Tensor<4>) -> (Features, Option<Tensor<1>>) {
        let repr = self.encoder.valid().forward(next_obs.clone());
        let mut recons = None;
        let concept = self.concept.as_ref().map(|model| {
            let cde = &self.config.cde;
            let embeddings = model.head.valid().forward(repr.clone());
            if self.explorations.iter().any(|e| e.needs_next_reconstruction()) {
                let logits = model.decoder.valid().forward(embeddings.c_plus.clone());
                let target = self.mask_target(&batch.last_next_obs_masks(), batch.batch_size);
                recons = Some(cde::bce_per_sample(logits, target));
            }
            let gate = Gate::training(cde.gate_source_train, &batch.next_obs_given_counts, &batch.next_obs_clean_counts);
            model.concept(&embeddings, gate, cde, &self.device)
        });
        (Features { repr, concept }, recons)
    }

    /// "Update Critic, E_θ and MP_φ using L_total": one backward of `loss`; the encoder steps from
    /// the gradient at its output `repr` (the convs' by hand, `encoder_grad.rs`), then the concept
    /// model, the critic, and each exploration method's own networks.
    fn step_critic(
        &mut self,
        loss: Tensor<1>,
        repr: &Tensor<2>,
        encoder_tape: EncoderTape,
        reconstruction: Option<Reconstruction>,
    ) -> Result<()> {
        let mut grads = loss.backward();
        if let Some(grad_repr) = repr.grad_remove(&mut grads) {
            let mut encoder_grads = self.encoder.backward(encoder_tape, grad_repr);
            self.encoder = self.encoder_opt.step("encoder", self.encoder.clone(), &mut encoder_grads);
        }
        if let (Some(model), Some(reconstruction)) = (self.concept.as_mut(), reconstruction) {
            model.step(&mut grads, reconstruction, self.config.cde.beta, &mut self.encoder_opt, &mut self.decoder_opt);
        }
        let mut critic_grads = GradientsParams::from_module(&mut grads, &self.critic);
        self.critic = self.critic_opt.step("critic", self.critic.clone(), &mut critic_grads);
        for exploration in &mut self.explorations {
            exploration.apply_gradients(&mut grads)?;
        }
        Ok(())
    }

    /// A batch side's network input on the inference device, `[B, C_in, H, W]` (RGBM: with its
    /// masks as channels).
    fn network_input_tensor(&self, frames: &[u8], masks: &[u8], count: usize) -> Tensor<4> {
        let mask_input = self.config.method.components().mask_input;
        let input = self.network_input(frames, mask_input.then_some(masks), count);
        let size = self.config.image_size;
        upload(input, [count, self.config.input_channels(), size, size], &self.device)
    }

    /// The newest frame's masks `[B, C, H, W]` (0/1 bytes) as the decoder's BCE target.
    fn mask_target(&self, masks: &[u8], count: usize) -> Tensor<4> {
        let size = self.config.image_size;
        upload(to_f32(masks), [count, self.config.num_concepts, size, size], &self.device)
    }

    /// DrQ-v2's `update_actor` on the detached features of the pre-step encoder, against the
    /// freshly updated critic (whose parameters take no gradient here).
    fn update_actor(&mut self, features: &Features, batch_size: usize, std: f64) -> Result<Vec<(String, Tensor<1>)>> {
        let a = self.config.action_dim;
        let features = features.detach();
        let mu = self.actor.forward(&features);
        let noise = upload(self.standard_normal(batch_size * a), [batch_size, a], &self.train_device);
        let action = drqv2::sample_action(mu.clone(), std, Some(self.config.stddev_clip), noise);
        let critic = self.critic.clone().no_grad();
        let (q1, q2) = critic.forward(&features, action.clone());
        let loss = drqv2::actor_loss(q1, q2);
        let mut grads = loss.backward();
        let mut actor_grads = GradientsParams::from_module(&mut grads, &self.actor);
        self.actor = self.actor_opt.step("actor", self.actor.clone(), &mut actor_grads);

        // log N(action; mu, std) summed over dimensions, batch mean; the Normal's entropy.
        let half_log_two_pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let mu = mu.detach().without_autodiff();
        let mean_abs = mu.clone().abs();
        let saturated = mean_abs.clone().greater_equal_elem(0.99).float().mean();
        let action = action.detach().without_autodiff();
        let log_prob = action
            .sub(mu)
            .div_scalar(std)
            .square()
            .mul_scalar(-0.5)
            .sum_dim(1)
            .mean()
            .sub_scalar(a as f64 * (std.ln() + half_log_two_pi));
        let entropy = a as f64 * (0.5 + half_log_two_pi + std.ln());
        Ok(vec![
            (names::ACTOR_LOSS.to_owned(), loss.detach().without_autodiff()),
            (names::ACTOR_LOGPROB.to_owned(), log_prob),
            (names::ACTOR_ENT.to_owned(), Tensor::from_data(TensorData::new(vec![entropy as f32], [1]), &self.device)),
            (names::ACTOR_MEAN_SATURATED.to_owned(), saturated),
            (names::ACTOR_MEAN_ABS.to_owned(), mean_abs.mean()),
        ])
    }
}
