//! The agent: DrQ-v2 (`act`, `update_critic`, `update_actor`, `update`) with the CDE concept model
//! and the exploration methods plugged in where the paper puts them (checkpoints: `checkpoint.rs`).

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use cde_core::{Batch, Mask, Schedule};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::adam::{Adam, AdamConfig};
use crate::cde::{self, ConceptEmbeddings, ConceptHead, ConceptHeadConfig, MaskDecoder, MaskDecoderConfig};
use crate::config::{AgentConfig, ConceptInput, GateSource, IntrinsicTiming, encoder_sizes};
use crate::drqv2::{self, Actor, Critic, Encoder, EncoderConfig, Features, HeadConfig};
use crate::error::{Error, Result};
use crate::exploration::{
    CollectionInput, Drnd, Exploration, ExplorationInput, PixelReward, ReconstructionLoss, ReconstructionReward,
};
use crate::init::LayerInit;
use crate::metrics::{Metrics, names};
use crate::params::{non_finite, soft_update};
use crate::rng::{stream, streams};

/// The concept head and mask decoder of the CDE variants.
#[derive(Clone, Debug)]
pub(crate) struct ConceptModel {
    pub(crate) head: ConceptHead,
    pub(crate) decoder: MaskDecoder,
}

/// CDE's reconstruction term of one critic update: the mean BCE (no autodiff, for the metrics),
/// the surrogate that carries β·L_recons into the graph at the decoder's hidden map, and the
/// transposed convs' hand-written gradients (`decoder_grad.rs`).
struct ReconTerms {
    loss: Tensor<1>,
    surrogate: Tensor<1>,
    deconv_grads: GradientsParams,
}

/// Where the gate p comes from in one forward pass.
enum Gate<'a> {
    /// Pixel counts of the newest frame's masks `[N, C]`: of the given masks (`given`), counted
    /// on the unshifted frame, or of the ground truth (`clean`).
    Counts(&'a [u32]),
    /// The decoder's own prediction.
    Predicted,
}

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

fn upload<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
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
        let sizes = encoder_sizes(config.image_size).expect("validated image size");
        let repr_dim = config.repr_dim();

        let mut init_rng = stream(seed, streams::INIT);
        let mut init = LayerInit { rng: &mut init_rng, device: &train_device };
        let encoder =
            EncoderConfig { input_channels: config.input_channels(), num_filters: config.num_filters }.init(&mut init);
        let concept = components.positive_embedding.then(|| {
            let head = ConceptHeadConfig {
                repr_dim,
                num_concepts: config.num_concepts,
                embedding_dim: config.cde.embedding_dim,
                negative_embedding: components.negative_embedding,
                kind: config.cde.head,
                trunk_dim: config.feature_dim,
            }
            .init(&mut init);
            let decoder = MaskDecoderConfig {
                embedding_dim: config.cde.embedding_dim,
                num_filters: config.num_filters,
                encoder_sizes: sizes,
            }
            .init(&mut init);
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
        let actor = heads.init_actor(&mut init);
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

    /// The encoder's input for `count` observations: RGB as f32, and for RGBM each frame's masks
    /// after its RGB channels, scaled to 0/255 so `/255 - 0.5` treats them like pixels.
    fn network_input(&self, frames: &[u8], masks: Option<&[u8]>, count: usize) -> Vec<f32> {
        if !self.config.method.components().mask_input {
            return to_f32(frames);
        }
        let masks = masks.expect("RGBM input needs masks (checked by the caller)");
        let plane = self.frame_pixels();
        let (k, c) = (self.config.frame_stack, self.config.num_concepts);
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

    fn check_observations(&self, frames: &[u8], masks: Option<&[u8]>, count: usize) -> Result<()> {
        let per_obs = 3 * self.config.frame_stack * self.frame_pixels();
        if count == 0 || frames.len() != count * per_obs {
            return Err(Error::shape(
                "observation",
                format!(
                    "expected {count} x [3K={}, {s}, {s}] = {} bytes, got {}",
                    3 * self.config.frame_stack,
                    count * per_obs,
                    frames.len(),
                    s = self.config.image_size
                ),
            ));
        }
        if let Some(masks) = masks {
            let per_masks = self.config.frame_stack * self.config.num_concepts * self.frame_pixels();
            if masks.len() != count * per_masks {
                return Err(Error::shape(
                    "masks",
                    format!(
                        "expected {count} x [K={}, C={}, {s}, {s}] = {} bytes, got {}",
                        self.config.frame_stack,
                        self.config.num_concepts,
                        count * per_masks,
                        masks.len(),
                        s = self.config.image_size
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Where the gate p comes from when acting with this `eval_mode` (with `false`, also in
    /// [`Agent::update`]): `cde.gate_source_eval` or `cde.gate_source_train`. `None` for methods
    /// without a concept head, which have no gate.
    pub fn gate_source(&self, eval_mode: bool) -> Option<GateSource> {
        let cde = &self.config.cde;
        self.concept.is_some().then_some(if eval_mode { cde.gate_source_eval } else { cde.gate_source_train })
    }

    /// The gate of one side of a replay batch in `update` (`cde.gate_source_train`):
    /// `given_counts` are the pixel counts of the newest frame's given masks on the unshifted
    /// frame `[B, C]` (as acting counts them), `clean_counts` its clean counts `[B, C]`.
    fn train_gate<'a>(&self, given_counts: &'a [u32], clean_counts: &'a [u32]) -> Gate<'a> {
        match self.config.cde.gate_source_train {
            GateSource::Given => Gate::Counts(given_counts),
            GateSource::Clean => Gate::Counts(clean_counts),
            GateSource::Predicted => Gate::Predicted,
        }
    }

    /// p = 1[#pixels >= eps] as a `[N, C]` tensor on `device`: from pixel counts, or from the
    /// decoder's logits.
    fn gate(&self, gate: Gate<'_>, decoder: &MaskDecoder, embeddings: &ConceptEmbeddings, device: &Device) -> Tensor<2> {
        let [count, concepts, _] = embeddings.c_plus.dims();
        match gate {
            Gate::Counts(counts) => upload(cde::gate_from_counts(counts, self.config.cde.eps), [count, concepts], device),
            Gate::Predicted => {
                let logits = decoder.forward(embeddings.c_plus.clone().detach().inner());
                cde::gate_from_logits(logits, self.config.cde.mask_threshold, self.config.cde.eps).to_device(device)
            }
        }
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
        let concept = self.concept.as_ref().zip(embeddings).map(|(model, embeddings)| {
            let p = self.gate(gate, &model.decoder.valid(), &embeddings, &self.device);
            cde::mix(&embeddings, p)
        });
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
        self.check_observations(obs, masks, count)?;
        if let Some(counts) = clean_counts {
            let expected = count * self.config.num_concepts;
            if counts.len() != expected {
                return Err(Error::shape(
                    "clean_counts",
                    format!("expected {count} x [C={}] = {expected} counts, got {}", self.config.num_concepts, counts.len()),
                ));
            }
        }
        let components = self.config.method.components();
        let source = self.gate_source(eval_mode);
        if masks.is_none() {
            if components.mask_input {
                return Err(Error::MasksRequired {
                    method: self.config.method.to_string(),
                    why: "RGBM reads the masks as input channels",
                    fix: "nothing: RGBM always needs a mask source",
                });
            }
            if source == Some(GateSource::Given) {
                return Err(Error::MasksRequired {
                    method: self.config.method.to_string(),
                    why: "the gate p comes from the given masks",
                    fix: if eval_mode { "cde.gate_source_eval = \"predicted\"" } else { "cde.gate_source_train = \"predicted\"" },
                });
            }
        }
        if clean_counts.is_none() && source == Some(GateSource::Clean) {
            return Err(Error::CleanCountsRequired {
                method: self.config.method.to_string(),
                why: "the gate p counts the clean masks when acting",
                fix: if eval_mode { "cde.gate_source_eval = \"predicted\"" } else { "cde.gate_source_train = \"given\"" },
            });
        }
        let action_dim = self.config.action_dim;
        if !eval_mode && step < self.config.num_expl_steps {
            return Ok((0..count * action_dim).map(|_| self.rng.random_range(-1.0f32..1.0)).collect());
        }
        let per_frame = self.config.num_concepts * self.frame_pixels();
        let given_counts = match (source, masks) {
            (Some(GateSource::Given), Some(m)) => {
                plane_counts(&newest_frame_masks(m, count, self.config.frame_stack, per_frame), self.frame_pixels())
            }
            _ => Vec::new(),
        };
        let gate = match (source, clean_counts) {
            (Some(GateSource::Given), _) => Gate::Counts(&given_counts),
            (Some(GateSource::Clean), Some(counts)) => Gate::Counts(counts),
            _ => Gate::Predicted,
        };
        let features = self.infer_features(obs, masks, count, gate);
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
        let mut total = vec![0.0f32; count];
        let collect = self.config.intrinsic_timing == IntrinsicTiming::Collect;
        if !collect || !self.explorations.iter().any(|e| e.rewards_at_collection()) {
            return Ok(total);
        }
        self.check_observations(obs, masks, count)?;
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
        for exploration in self.explorations.iter_mut().filter(|e| e.rewards_at_collection()) {
            let Some(reward) = exploration.collection_reward(&collection)? else { continue };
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

    /// The decoder's mask probabilities for `count` observations `[N, 3K, H, W]`: `[N, C, H, W]`
    /// (CDE variants), for evaluation overlays.
    ///
    /// # Errors
    /// A method without a concept head, or wrong buffer sizes.
    pub fn predicted_mask_probabilities(&self, obs: &[u8], count: usize) -> Result<Vec<f32>> {
        let model = self.concept.as_ref().ok_or_else(|| Error::NoConceptHead { method: self.config.method.to_string() })?;
        self.check_observations(obs, None, count)?;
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

    fn check_batch(&self, batch: &Batch) -> Result<()> {
        let c = &self.config;
        let mismatch = |what: &str, got: usize, want: usize, field: &str| {
            Error::shape("batch", format!("{what} is {got} but the agent's `{field}` is {want}"))
        };
        if batch.batch_size == 0 {
            return Err(Error::shape("batch", "is empty".to_owned()));
        }
        if batch.frame_stack != c.frame_stack {
            return Err(mismatch("frame_stack", batch.frame_stack, c.frame_stack, "frame_stack"));
        }
        if batch.height != c.image_size || batch.width != c.image_size {
            return Err(Error::shape(
                "batch",
                format!("frames are {}x{} but the agent's `image_size` is {}", batch.width, batch.height, c.image_size),
            ));
        }
        if batch.action_dim != c.action_dim {
            return Err(mismatch("action_dim", batch.action_dim, c.action_dim, "action_dim"));
        }
        if c.method.uses_masks() && batch.num_concepts != c.num_concepts {
            return Err(mismatch("num_concepts", batch.num_concepts, c.num_concepts, "num_concepts"));
        }
        let b = batch.batch_size;
        let plane = self.frame_pixels();
        let expect = |what: &'static str, got: usize, want: usize| {
            if got == want { Ok(()) } else { Err(Error::shape(what, format!("expected {want} values, got {got}"))) }
        };
        expect("batch.obs", batch.obs.len(), b * 3 * c.frame_stack * plane)?;
        expect("batch.next_obs", batch.next_obs.len(), b * 3 * c.frame_stack * plane)?;
        expect("batch.action", batch.action.len(), b * c.action_dim)?;
        expect("batch.reward", batch.reward.len(), b)?;
        expect("batch.intrinsic_reward", batch.intrinsic_reward.len(), b)?;
        expect("batch.discount", batch.discount.len(), b)?;
        if c.method.uses_masks() {
            let masks = b * c.frame_stack * c.num_concepts * plane;
            expect("batch.obs_masks", batch.obs_masks.len(), masks)?;
            expect("batch.next_obs_masks", batch.next_obs_masks.len(), masks)?;
        }
        if self.gate_source(false) == Some(GateSource::Clean) {
            if batch.obs_clean_counts.is_empty() || batch.next_obs_clean_counts.is_empty() {
                return Err(Error::CleanCountsRequired {
                    method: c.method.to_string(),
                    why: "the batch has no obs_clean_counts / next_obs_clean_counts",
                    fix: "cde.gate_source_train = \"given\"",
                });
            }
            expect("batch.obs_clean_counts", batch.obs_clean_counts.len(), b * c.num_concepts)?;
            expect("batch.next_obs_clean_counts", batch.next_obs_clean_counts.len(), b * c.num_concepts)?;
        }
        if self.gate_source(false) == Some(GateSource::Given) {
            // Counted on the unshifted frames by the replay (`ReplayBuffer::sample` fills them).
            expect("batch.obs_given_counts", batch.obs_given_counts.len(), b * c.num_concepts)?;
            expect("batch.next_obs_given_counts", batch.next_obs_given_counts.len(), b * c.num_concepts)?;
        }
        Ok(())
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
        self.check_batch(batch)?;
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

    /// DrQ-v2's `update_critic`, with CDE's concept model and the exploration methods. Returns the
    /// (pre-step) features of `obs` for the actor and the critic's metrics.
    #[allow(clippy::type_complexity)]
    fn update_critic(
        &mut self,
        batch: &Batch,
        step: u64,
        std: f64,
        scalars: &mut Vec<(String, Tensor<1>)>,
    ) -> Result<(Features, Vec<(String, Tensor<1>)>)> {
        let b = batch.batch_size;
        let size = self.config.image_size;
        let channels = self.config.input_channels();
        let mask_input = self.config.method.components().mask_input;
        let obs_input = self.network_input(&batch.obs, mask_input.then_some(&batch.obs_masks[..]), b);
        let next_input = self.network_input(&batch.next_obs, mask_input.then_some(&batch.next_obs_masks[..]), b);
        let obs = upload(obs_input, [b, channels, size, size], &self.device);
        let next_obs = upload(next_input, [b, channels, size, size], &self.device);
        let wants_next_recon = self.explorations.iter().any(|e| e.needs_next_reconstruction());

        // Features of obs. The graph starts at the encoder's output; the encoder's own gradient
        // is computed by hand from this leaf's gradient (encoder_grad.rs: much faster on the CPU).
        let (repr, encoder_tape) = self.encoder.forward_taped(obs.clone());
        let repr = Tensor::from_inner(repr).require_grad();
        let mut recon = None;
        let mut reconstruction = None;
        let mut visible = None;
        let concept = match &self.concept {
            None => None,
            Some(model) => {
                let embeddings = model.head.forward(repr.clone());
                let masks = batch.last_obs_masks();
                let target = upload(to_f32(&masks), [b, self.config.num_concepts, size, size], &self.device);
                // The decoder's transposed convs run outside the graph with a hand-written
                // backward (decoder_grad.rs); β·L_recons reaches its first layer, c+, the head and
                // the encoder through the surrogate sum(hidden · dL/dhidden).
                let hidden = model.decoder.hidden(embeddings.c_plus.clone());
                let (logits, tape) = model.decoder.deconvs_taped(hidden.clone(), self.config.num_concepts);
                let per_sample = cde::bce_per_sample(logits.clone(), target.clone());
                let grad_logits = cde::bce_gradient(logits, target).mul_scalar(self.config.cde.beta);
                let (deconv_grads, grad_hidden) = model.decoder.deconvs_backward(tape, grad_logits);
                let gate = self.train_gate(&batch.obs_given_counts, &batch.obs_clean_counts);
                let p = self.gate(gate, &model.decoder.valid(), &embeddings, &self.device);
                visible = Some(p.clone().mean());
                recon = Some(ReconTerms {
                    loss: per_sample.clone().mean(),
                    surrogate: hidden.mul(Tensor::from_inner(grad_hidden)).sum(),
                    deconv_grads,
                });
                reconstruction = Some(ReconstructionLoss { obs: per_sample, next_obs: None });
                Some(cde::mix(&embeddings, Tensor::from_inner(p)))
            }
        };
        let features = Features { repr: repr.clone(), concept };

        // Features of next_obs with the online encoder, without gradient.
        let next_repr = self.encoder.valid().forward(next_obs.clone());
        let next_concept = match &self.concept {
            None => None,
            Some(model) => {
                let decoder = model.decoder.valid();
                let embeddings = model.head.valid().forward(next_repr.clone());
                if wants_next_recon {
                    let masks = batch.last_next_obs_masks();
                    let target = upload(to_f32(&masks), [b, self.config.num_concepts, size, size], &self.device);
                    let logits = decoder.forward(embeddings.c_plus.clone());
                    if let Some(r) = reconstruction.as_mut() {
                        r.next_obs = Some(cde::bce_per_sample(logits, target));
                    }
                }
                let gate = self.train_gate(&batch.next_obs_given_counts, &batch.next_obs_clean_counts);
                let p = self.gate(gate, &decoder, &embeddings, &self.device);
                Some(cde::mix(&embeddings, p))
            }
        };
        let next_features = Features { repr: next_repr, concept: next_concept };

        // Intrinsic rewards and auxiliary losses. A method that rewarded at collection time
        // (Algorithm 1) has its reward in the batch's n-step `intrinsic_reward` already.
        let collect = self.config.intrinsic_timing == IntrinsicTiming::Collect;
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
        // r_int summed over the n-step window as stored at collection, plus update-time rewards.
        let mut intrinsic = upload(batch.intrinsic_reward.clone(), [b], &self.device);
        let mut auxiliary: Vec<Tensor<1>> = Vec::new();
        for exploration in &mut self.explorations {
            let reward_at_update = !(collect && exploration.rewards_at_collection());
            let output = exploration.evaluate(&ExplorationInput { reward_at_update, ..input })?;
            let name = exploration.name().to_owned();
            if let Some(reward) = output.intrinsic_reward.filter(|_| reward_at_update) {
                let reward = reward.without_autodiff();
                if reward.dims() != [b] {
                    return Err(Error::Exploration {
                        name,
                        message: format!("intrinsic reward has shape {:?}, expected [{b}]", reward.dims()),
                    });
                }
                intrinsic = intrinsic.add(reward);
            }
            auxiliary.extend(output.auxiliary_loss);
            for (metric, value) in output.metrics {
                scalars.push((format!("{name}/{metric}"), value.detach().without_autodiff().reshape([1])));
            }
        }

        // The TD target, without gradient.
        let next_mu = self.actor.valid().forward(&next_features);
        let noise = upload(self.standard_normal(b * self.config.action_dim), [b, self.config.action_dim], &self.device);
        let next_action = drqv2::sample_action(next_mu, std, Some(self.config.stddev_clip), noise);
        let (target_q1, target_q2) = self.critic_target.forward(&next_features, next_action);
        let extrinsic = upload(batch.reward.clone(), [b, 1], &self.device);
        let reward = extrinsic.clone().add(intrinsic.clone().reshape([b, 1]));
        let discount = upload(batch.discount.clone(), [b, 1], &self.device);
        let target_q = drqv2::td_target(reward, discount, target_q1, target_q2);

        // The critic's loss, plus CDE's reconstruction loss and the auxiliary losses.
        let action = upload(batch.action.clone(), [b, self.config.action_dim], &self.train_device);
        let (q1, q2) = self.critic.forward(&features, action);
        let critic_loss = drqv2::critic_loss(q1.clone(), q2.clone(), Tensor::from_inner(target_q.clone()));
        // What is back-propagated (the surrogate stands for β·L_recons) and what is reported.
        let (mut total, mut reported_total) = match &recon {
            Some(terms) => {
                let alpha = self.config.cde.alpha;
                let reported = critic_loss.clone().detach().inner().mul_scalar(alpha).add(terms.loss.clone().mul_scalar(self.config.cde.beta));
                (critic_loss.clone().mul_scalar(alpha).add(terms.surrogate.clone()), reported)
            }
            None => (critic_loss.clone(), critic_loss.clone().detach().inner()),
        };
        for loss in auxiliary {
            reported_total = reported_total.add(loss.clone().detach().inner());
            total = total.add(loss);
        }
        let mut grads = total.backward();
        if let Some(grad_repr) = repr.grad_remove(&mut grads) {
            let mut encoder_grads = self.encoder.backward(encoder_tape, grad_repr);
            self.encoder = self.encoder_opt.step("encoder", self.encoder.clone(), &mut encoder_grads);
        }
        if let Some(model) = self.concept.as_mut() {
            let mut head_grads = GradientsParams::from_module(&mut grads, &model.head);
            model.head = self.encoder_opt.step("concept_head", model.head.clone(), &mut head_grads);
            let mut decoder_grads = GradientsParams::from_module(&mut grads, &model.decoder);
            if let Some(terms) = recon.as_mut() {
                model.decoder.move_deconv_gradients(std::mem::take(&mut terms.deconv_grads), &mut decoder_grads);
            }
            model.decoder = self.decoder_opt.step("decoder", model.decoder.clone(), &mut decoder_grads);
        }
        let mut critic_grads = GradientsParams::from_module(&mut grads, &self.critic);
        self.critic = self.critic_opt.step("critic", self.critic.clone(), &mut critic_grads);
        for exploration in &mut self.explorations {
            exploration.apply_gradients(&mut grads)?;
        }

        let plain = |t: Tensor<1>| t.detach().without_autodiff();
        let mut metrics = vec![
            (names::CRITIC_TARGET_Q.to_owned(), target_q.mean()),
            (names::CRITIC_Q1.to_owned(), plain(q1.mean())),
            (names::CRITIC_Q2.to_owned(), plain(q2.mean())),
            (names::CRITIC_LOSS.to_owned(), plain(critic_loss)),
            (names::BATCH_REWARD.to_owned(), extrinsic.mean()),
        ];
        if !self.explorations.is_empty() {
            metrics.push((names::INTRINSIC_REWARD.to_owned(), intrinsic.mean()));
        }
        if let Some(recon) = recon.map(|terms| terms.loss) {
            metrics.push((names::CDE_RECONS_LOSS.to_owned(), plain(recon)));
            metrics.push((names::CDE_TOTAL_LOSS.to_owned(), reported_total));
        }
        if let Some(v) = visible {
            metrics.push((names::CDE_VISIBLE_FRACTION.to_owned(), v));
        }
        Ok((features, metrics))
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
        ])
    }
}
