//! `AgentConfig`: every knob of DrQ-v2, CDE and the baselines, with the paper's or DrQ-v2's
//! defaults. Fields the paper leaves open carry `[ASSUMPTION]` in
//! their docs, with the proposed default.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which agent to build: the paper's baselines (RGB = DrQ-v2, RGBM, and DRND after yk7333/DRND), CDE,
/// and the rows of the ablation table (Tbl. "Ablation studies": PE positive embedding, NE negative
/// embedding, RR reconstruction reward, PR pixel reward).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Plain DrQ-v2 on the stacked RGB frames.
    Rgb,
    /// RGB plus the concept masks as extra channels of every frame, plus the pixel-count
    /// shaping reward.
    Rgbm,
    /// RGB with the DRND intrinsic reward.
    RgbDrnd,
    /// RGBM with the DRND intrinsic reward.
    RgbmDrnd,
    /// Concept-Driven Exploration: PE + NE + RR.
    Cde,
    /// Ablation row 1: PE + NE + RR + PR.
    CdeRow1,
    /// Ablation row 2: PE + NE + PR.
    CdeRow2,
    /// Ablation row 3: PE + PR.
    CdeRow3,
    /// Ablation row 4: PE + RR.
    CdeRow4,
    /// Ablation row 5: PE + NE.
    CdeRow5,
}

/// What a [`Method`] is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Components {
    /// The masks are extra input channels of every frame (RGBM).
    pub mask_input: bool,
    /// A concept head produces the positive embedding c+ (PE) and a mask decoder reconstructs the
    /// masks from it (the CDE variants).
    pub positive_embedding: bool,
    /// The concept head also produces c- and the gate mixes them (NE).
    pub negative_embedding: bool,
    /// The intrinsic reward γ·clip(L_recons, 0, 1) (RR).
    pub reconstruction_reward: bool,
    /// The pixel-count shaping reward (PR; part of RGBM).
    pub pixel_reward: bool,
    /// The DRND intrinsic reward.
    pub drnd: bool,
}

impl Method {
    /// Every method, in the order of the paper (baselines, CDE, ablation rows).
    pub const ALL: [Method; 10] = [
        Method::Rgb,
        Method::Rgbm,
        Method::RgbDrnd,
        Method::RgbmDrnd,
        Method::Cde,
        Method::CdeRow1,
        Method::CdeRow2,
        Method::CdeRow3,
        Method::CdeRow4,
        Method::CdeRow5,
    ];

    /// The name used in configs and run directories (`rgb`, `rgbm-drnd`, `cde-row3`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Method::Rgb => "rgb",
            Method::Rgbm => "rgbm",
            Method::RgbDrnd => "rgb-drnd",
            Method::RgbmDrnd => "rgbm-drnd",
            Method::Cde => "cde",
            Method::CdeRow1 => "cde-row1",
            Method::CdeRow2 => "cde-row2",
            Method::CdeRow3 => "cde-row3",
            Method::CdeRow4 => "cde-row4",
            Method::CdeRow5 => "cde-row5",
        }
    }

    /// The building blocks of this method.
    pub fn components(self) -> Components {
        let none = Components {
            mask_input: false,
            positive_embedding: false,
            negative_embedding: false,
            reconstruction_reward: false,
            pixel_reward: false,
            drnd: false,
        };
        let concept = |ne: bool, rr: bool, pr: bool| Components {
            positive_embedding: true,
            negative_embedding: ne,
            reconstruction_reward: rr,
            pixel_reward: pr,
            ..none
        };
        match self {
            Method::Rgb => none,
            Method::Rgbm => Components { mask_input: true, pixel_reward: true, ..none },
            Method::RgbDrnd => Components { drnd: true, ..none },
            Method::RgbmDrnd => {
                Components { mask_input: true, pixel_reward: true, drnd: true, ..none }
            }
            Method::Cde => concept(true, true, false),
            Method::CdeRow1 => concept(true, true, true),
            Method::CdeRow2 => concept(true, false, true),
            Method::CdeRow3 => concept(false, false, true),
            Method::CdeRow4 => concept(false, true, false),
            Method::CdeRow5 => concept(true, false, false),
        }
    }

    /// Whether the method reads the given masks during training (as input, target or reward).
    pub fn uses_masks(self) -> bool {
        let c = self.components();
        c.mask_input || c.positive_embedding || c.pixel_reward
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = Error;

    fn from_str(text: &str) -> Result<Method> {
        Method::ALL.into_iter().find(|m| m.name() == text).ok_or_else(|| {
            let valid: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
            Error::config("method", format!("is `{text}`; valid methods are {}", valid.join(", ")))
        })
    }
}

/// Where the visibility gate p = 1[#pixels >= eps] of a concept comes from (`cde.eps` is eps).
/// The one place this choice is made: [`CdeConfig::gate_source_train`] for updates and acting
/// while training, [`CdeConfig::gate_source_eval`] for evaluation and deployment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GateSource {
    /// `given`: counts the mask the agent is given (VLM, ground truth or noisy; the replay's
    /// `obs_masks`): training, [PAPER].
    Given,
    /// `clean`: counts the ground-truth mask (the replay's `obs_clean_counts`), so that i.i.d.
    /// noise, which sets ~q·H·W pixels of every noisy mask, does not hold the gate open
    /// ([ASSUMPTION]: the paper does not say which mask gates its noisy-mask runs). Needs the env's
    /// ground truth: training, or evaluation in simulation.
    Clean,
    /// `predicted`: counts the decoder's own mask, sigmoid(decoder(c+)) > `mask_threshold`:
    /// deployment, [PAPER]; needs no mask at all.
    Predicted,
}

impl GateSource {
    /// The name used in configs (`given`, `clean`, `predicted`).
    pub fn name(self) -> &'static str {
        match self {
            GateSource::Given => "given",
            GateSource::Clean => "clean",
            GateSource::Predicted => "predicted",
        }
    }
}

impl std::fmt::Display for GateSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which layers turn the encoder's features into c+ and c- ([ASSUMPTION]: the paper gives no layout).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConceptHeadKind {
    /// CEM's context generator: Linear(repr -> 2m) per concept, LeakyReLU(0.01).
    Cem,
    /// A DrQ-style trunk Linear(repr -> feature_dim), LayerNorm, tanh, then Linear(-> 2m); cheaper.
    Trunk,
}

/// What the actor and critic read in a CDE variant ([ASSUMPTION]: the paper does not say whether c
/// replaces the trunk output or joins it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConceptInput {
    /// The concept embedding c alone replaces the DrQ-v2 trunk output (the literal reading).
    Concept,
    /// concat(trunk(h), c): the actor and critic keep their trunks and also read c.
    TrunkAndConcept,
}

/// When intrinsic rewards are computed (`intrinsic_timing`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IntrinsicTiming {
    /// `collect`: after each env step, on the new observation o_{t+1} (no augmentation, the
    /// current networks, the given mask of o_{t+1}), stored with the transition, so the n-step
    /// return sums r_env + r_int per step ([`crate::Agent::collection_rewards`]). [PAPER]
    /// Algorithm 1, lines 4-9; for RGBM's pixel reward an [ASSUMPTION] (the paper does not say);
    /// DRND's bonus as its rollouts compute it (yk7333/DRND `online/train.py`).
    Collect,
    /// `update`: on each sampled replay batch, inside [`crate::Agent::update`], on the augmented
    /// frame the method's `reward_frame` names, added once to the n-step return. Kept as an
    /// ablation: the reward then does not depend on the action of the sampled step and reaches
    /// the policy only through bootstrapping.
    Update,
}

impl IntrinsicTiming {
    /// The name used in configs (`collect`, `update`).
    pub fn name(self) -> &'static str {
        match self {
            IntrinsicTiming::Collect => "collect",
            IntrinsicTiming::Update => "update",
        }
    }
}

/// What the intrinsic rewards of the steps before the agent's first update are
/// (`intrinsic_before_first_update`). During DrQ-v2's seed phase (the first `num_seed_frames`,
/// random actions, no update) CDE's untrained decoder predicts p = 0.5 everywhere, so its
/// reconstruction reward is γ·clip(BCE, 0, 1) = 0.5·ln 2 = 0.347 on every step, on start-pose
/// states, and stays in the replay for the whole run; RGBM's pixel reward and DRND's bonus are
/// likewise paid by networks that have not learned anything. Algorithm 1 is silent on the seed
/// phase.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeforeFirstUpdate {
    /// Stored as the methods compute them (Algorithm 1 read literally; every run before
    /// December 23, 2026).
    #[default]
    Paid,
    /// Stored as 0 until the first update; the methods still run (their state advances as with
    /// `paid`), so only the stored rewards of those steps differ.
    Zero,
}

impl BeforeFirstUpdate {
    /// The name used in configs (`paid`, `zero`).
    pub fn name(self) -> &'static str {
        match self {
            BeforeFirstUpdate::Paid => "paid",
            BeforeFirstUpdate::Zero => "zero",
        }
    }
}

/// Which frame of a replay sample an intrinsic reward is computed on when
/// `intrinsic_timing = update` (with `collect`, it is always the new observation o_{t+1}).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardFrame {
    /// The sample's `obs` (the frame the action was taken in).
    Obs,
    /// The sample's `next_obs` (n steps later).
    NextObs,
}

/// Which frames DRND's networks see.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DrndInput {
    /// The newest frame of the agent's input (3 channels, 3 + C for RGBM), as DRND's Atari code
    /// feeds its last frame.
    LastFrame,
    /// The whole stacked input.
    Stack,
}

/// The concept head, mask decoder and reconstruction reward of the CDE variants (paper
/// §"Concept-Driven Exploration"; the head after CEM, mateoespinosa/cem `cem/models/cem.py`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CdeConfig {
    /// α, weight of L_critic in L_total = α·L_critic + β·L_recons. [ASSUMPTION] 1.0.
    pub alpha: f64,
    /// β, weight of L_recons. [ASSUMPTION] 1.0.
    pub beta: f64,
    /// γ of the intrinsic reward γ·clip(L_recons, 0, 1) (`gamma_int`). [ASSUMPTION] 0.5, the
    /// middle of 0.1–1.0: the paper gives no value.
    pub gamma: f64,
    /// ε, the pixel count from which a concept counts as visible (p = 1), whichever mask the gate
    /// counts. The run's only gate threshold. [PAPER] 20 (`cde_core::PAPER_VISIBILITY_THRESHOLD_PX`).
    pub eps: u32,
    /// m, the size of c+ and c- per concept. [ASSUMPTION] 50, so c is as wide as DrQ-v2's
    /// feature (CEM's own default is 16).
    pub embedding_dim: usize,
    /// The layers of the concept head. [ASSUMPTION] `trunk`: with CEM's own layout (`cem`, an
    /// unnormalised LeakyReLU layer on the 39200 features) feeding c alone to the actor and
    /// critic, CDE did worse than a random policy on the crate's learning test (return -30.9 vs
    /// -25.4), while the DrQ-style trunk learns it (-9.5, DrQ-v2 itself -10.1).
    pub head: ConceptHeadKind,
    /// What the actor and critic read. [ASSUMPTION] `concept`.
    ///
    /// What CDE's critic then is, with the default `head = trunk`: DrQ-v2's 39200 -> 50 trunk
    /// (Linear, LayerNorm, tanh) sits in the **online** concept head, shared by actor and critic
    /// and trained by α·L_critic + β·L_recons; the actor and critic have no trunk of their own,
    /// so the target critic's EMA covers only the two Q MLPs, and the TD target reads c from the
    /// online encoder and head (DrQ-v2 keeps an EMA copy of the critic's trunk). The actor, as in
    /// DrQ-v2, trains on detached features, so no actor gradient reaches the trunk. With
    /// `trunk-and-concept` the actor and critic keep DrQ-v2's own trunks beside c: the target
    /// critic is then an EMA of the critic's trunk and Q MLPs, DrQ-v2's semantics.
    pub input: ConceptInput,
    /// Source of p in `update` and when acting with `eval_mode = false`: `given`, `clean` or
    /// `predicted` ([`GateSource`]). [PAPER] `given`; `clean` for noisy-mask runs whose gate
    /// should see the ground truth.
    pub gate_source_train: GateSource,
    /// Source of p when acting with `eval_mode = true` (evaluation, deployment). [PAPER]
    /// `predicted`: deployment needs no mask source.
    pub gate_source_eval: GateSource,
    /// Probability above which a predicted mask pixel is on. [ASSUMPTION] 0.5.
    pub mask_threshold: f64,
    /// Frame the reconstruction reward is computed on with `intrinsic_timing = update`; with
    /// `collect` (the default) it is o_{t+1}, as in the paper. [ASSUMPTION] `obs`.
    pub reward_frame: RewardFrame,
}

impl Default for CdeConfig {
    fn default() -> CdeConfig {
        CdeConfig {
            alpha: 1.0,
            beta: 1.0,
            gamma: 0.5,
            eps: cde_core::PAPER_VISIBILITY_THRESHOLD_PX,
            embedding_dim: 50,
            head: ConceptHeadKind::Trunk,
            input: ConceptInput::Concept,
            gate_source_train: GateSource::Given,
            gate_source_eval: GateSource::Predicted,
            mask_threshold: 0.5,
            reward_frame: RewardFrame::Obs,
        }
    }
}

/// The pixel-count shaping reward of RGBM and of the PR ablation rows ([PAPER]; its normalisation
/// and coefficient are an [ASSUMPTION]: the paper gives no exact form).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PixelRewardConfig {
    /// k in r = k·(#mask pixels)/(H·W), averaged over concepts, so r <= k. [ASSUMPTION] 1.0.
    pub coef: f64,
    /// Frame whose mask is counted with `intrinsic_timing = update`. [ASSUMPTION] `next-obs`.
    /// With `collect` (the default) the unshifted given mask of o_{t+1} is counted, at collection
    /// time like CDE's r_int in the paper's Algorithm 1 ([ASSUMPTION] for RGBM).
    pub frame: RewardFrame,
}

impl Default for PixelRewardConfig {
    fn default() -> PixelRewardConfig {
        PixelRewardConfig { coef: 1.0, frame: RewardFrame::NextObs }
    }
}

/// Distributional Random Network Distillation (yk7333/DRND at HEAD, `online/agents.py`,
/// `online/model.py`), adapted to DrQ-v2 ([ASSUMPTION]: the paper does not say how it ported DRND).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DrndConfig {
    /// N, the number of frozen random target networks. [SRC DRND] 5.
    pub num_targets: usize,
    /// α of the bonus α·b1 + (1-α)·b2. [SRC DRND HEAD] 0.95.
    pub alpha: f64,
    /// d, the width of the target and predictor outputs. [SRC DRND] 512.
    pub output_dim: usize,
    /// Adam learning rate of the predictor. [SRC DRND] 1e-4.
    pub lr: f64,
    /// Fraction of the batch the predictor is trained on. [SRC DRND] 0.25.
    pub update_proportion: f64,
    /// Normalised observations are clipped to [-obs_clip, obs_clip]. [SRC DRND] 5.
    pub obs_clip: f64,
    /// Scale of the normalised bonus (URLB's rnd_scale). [SRC url_benchmark] 1.0.
    pub coef: f64,
    /// Frames the networks see. [ASSUMPTION] `last-frame`.
    pub input: DrndInput,
    /// Frame the predictor is trained on (and, with `intrinsic_timing = update`, the bonus
    /// computed on). [ASSUMPTION] `next-obs`: the paper's DRND port is unknown. With `collect` the
    /// bonus is that of o_{t+1} without augmentation, as DRND's rollouts compute it.
    pub reward_frame: RewardFrame,
}

impl Default for DrndConfig {
    fn default() -> DrndConfig {
        DrndConfig {
            num_targets: 5,
            alpha: 0.95,
            output_dim: 512,
            lr: 1e-4,
            update_proportion: 0.25,
            obs_clip: 5.0,
            coef: 1.0,
            input: DrndInput::LastFrame,
            reward_frame: RewardFrame::NextObs,
        }
    }
}

/// Everything that fixes an agent. Written to the run directory before step 0; with a checkpoint
/// it rebuilds the agent exactly. DrQ-v2 hyperparameters keep their names from
/// `facebookresearch/drqv2:cfgs/config.yaml`. `nstep`, `discount` and `batch_size` live in the
/// replay buffer's config: the batch arrives with the n-step return and γ^n already applied.
///
/// ```
/// use cde_agents::{AgentConfig, Method};
///
/// let config: AgentConfig = serde_json::from_str(r#"{ "method": "cde", "cde": { "eps": 10 } }"#)?;
/// assert_eq!(config.method, Method::Cde);
/// assert_eq!(config.cde.eps, 10);
/// assert_eq!(config.feature_dim, 50); // everything else keeps its default
/// assert!(serde_json::from_str::<AgentConfig>(r#"{ "feature_dims": 50 }"#).is_err());
/// # Ok::<(), serde_json::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Which agent (`rgb`, `rgbm`, `rgb-drnd`, `rgbm-drnd`, `cde`, `cde-row1` .. `cde-row5`).
    /// Default `cde`.
    pub method: Method,
    /// Height and width of a frame in pixels. [PAPER] 84.
    pub image_size: usize,
    /// Frames stacked per observation (K). [PAPER, drqv2] 3.
    pub frame_stack: usize,
    /// Concepts, one mask each (C). [PAPER] 1 (the target object).
    pub num_concepts: usize,
    /// Action dimension (A). 4 for the CDE tasks (dx, dy, dz, gripper).
    pub action_dim: usize,
    /// Channels of every encoder conv. [SRC drqv2] 32 (hard-coded there).
    pub num_filters: usize,
    /// Width of the actor and critic trunks. [SRC drqv2] 50.
    pub feature_dim: usize,
    /// Width of the policy and Q heads. [SRC drqv2] 1024.
    pub hidden_dim: usize,
    /// Adam learning rate of every network. [SRC drqv2] 1e-4.
    pub lr: f64,
    /// Adam ε. [SRC PyTorch default] 1e-8 (Burn's own default is 1e-5).
    pub adam_eps: f64,
    /// τ of the target critic's EMA. [SRC drqv2] 0.01.
    pub critic_target_tau: f64,
    /// One update every this many agent steps ([`crate::Agent::should_update`]). [SRC drqv2] 2.
    pub update_every_steps: u64,
    /// Agent steps of uniform random actions at the start of training. [SRC drqv2] 2000.
    pub num_expl_steps: u64,
    /// Exploration std as a DrQ-v2 schedule string over agent steps. [ASSUMPTION] (the paper names
    /// none) `linear(1.0,0.1,100000)` (DrQ-v2's easy-task schedule, `cfgs/task/easy.yaml`).
    pub stddev_schedule: String,
    /// Clip of the exploration noise in the actor and target updates. [SRC drqv2] 0.3.
    pub stddev_clip: f64,
    /// When the intrinsic rewards are computed: `collect` (after each env step, stored with the
    /// transition) or `update` (on each replay batch) ([`IntrinsicTiming`]). [PAPER] `collect`.
    pub intrinsic_timing: IntrinsicTiming,
    /// The collection-time intrinsic rewards of the steps before the first update: `paid` or
    /// `zero` ([`BeforeFirstUpdate`]; applies to every method that rewards at collection: CDE's
    /// reconstruction reward, RGBM's pixel reward, DRND). [ASSUMPTION] `paid`, Algorithm 1 read
    /// literally, kept until the seed-phase diagnostic (docs/results.md) decides the default.
    pub intrinsic_before_first_update: BeforeFirstUpdate,
    /// The concept head, decoder and reconstruction reward (CDE variants).
    pub cde: CdeConfig,
    /// The pixel-count shaping reward (RGBM, RGBM-DRND, ablation rows with PR).
    pub pixel_reward: PixelRewardConfig,
    /// DRND (RGB-DRND, RGBM-DRND).
    pub drnd: DrndConfig,
}

impl Default for AgentConfig {
    fn default() -> AgentConfig {
        AgentConfig {
            method: Method::Cde,
            image_size: 84,
            frame_stack: 3,
            num_concepts: 1,
            action_dim: 4,
            num_filters: 32,
            feature_dim: 50,
            hidden_dim: 1024,
            lr: 1e-4,
            adam_eps: 1e-8,
            critic_target_tau: 0.01,
            update_every_steps: 2,
            num_expl_steps: 2000,
            stddev_schedule: "linear(1.0,0.1,100000)".to_owned(),
            stddev_clip: 0.3,
            intrinsic_timing: IntrinsicTiming::Collect,
            intrinsic_before_first_update: BeforeFirstUpdate::Paid,
            cde: CdeConfig::default(),
            pixel_reward: PixelRewardConfig::default(),
            drnd: DrndConfig::default(),
        }
    }
}

/// Output side of a valid (no padding) conv: `floor((size - kernel) / stride) + 1`, or `None`
/// when the input is smaller than the kernel.
pub(crate) fn conv_out(size: usize, kernel: usize, stride: usize) -> Option<usize> {
    (size >= kernel).then(|| (size - kernel) / stride + 1)
}

impl AgentConfig {
    /// The default config of `method`.
    pub fn for_method(method: Method) -> AgentConfig {
        AgentConfig { method, ..AgentConfig::default() }
    }

    /// Parses a JSON config, refusing unknown fields, then validates it.
    pub fn from_json(text: &str) -> Result<AgentConfig> {
        let config: AgentConfig =
            serde_json::from_str(text).map_err(|e| Error::ConfigParse { message: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Input channels per frame: 3 (RGB), or 3 + C when the masks are input channels (RGBM).
    pub fn channels_per_frame(&self) -> usize {
        if self.method.components().mask_input { 3 + self.num_concepts } else { 3 }
    }

    /// Channels of the encoder's input: `channels_per_frame * frame_stack` (9 for RGB, 12 for
    /// RGBM with one concept).
    pub fn input_channels(&self) -> usize {
        self.channels_per_frame() * self.frame_stack
    }

    /// Side of the encoder's last feature map: 84 -> 41 -> 39 -> 37 -> 35.
    pub fn encoder_output_size(&self) -> usize {
        encoder_sizes(self.image_size).map_or(0, |s| s[4])
    }

    /// Width of the encoder's flattened output: `num_filters * side^2` (39200 at full size).
    pub fn repr_dim(&self) -> usize {
        self.num_filters * self.encoder_output_size().pow(2)
    }

    /// Width of the concept embedding c fed to the actor and critic: `num_concepts * m`.
    pub fn concept_dim(&self) -> usize {
        self.num_concepts * self.cde.embedding_dim
    }

    /// The exploration std at agent step `step`.
    pub fn stddev(&self, step: u64) -> Result<f64> {
        Ok(self.schedule()?.value(step))
    }

    pub(crate) fn schedule(&self) -> Result<cde_core::Schedule> {
        cde_core::Schedule::parse(&self.stddev_schedule)
            .map_err(|e| Error::config("stddev_schedule", e.to_string()))
    }

    /// Checks every field; the error names the first bad one and what would be accepted.
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &'static str, value: usize| {
            if value == 0 { Err(Error::config(field, "must be at least 1")) } else { Ok(()) }
        };
        let finite_positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, format!("must be a finite number > 0, got {value}")))
            }
        };
        let finite_non_negative = |field: &'static str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, format!("must be a finite number >= 0, got {value}")))
            }
        };
        if encoder_sizes(self.image_size).is_none() {
            return Err(Error::config(
                "image_size",
                format!(
                    "is {}, too small for the encoder (3x3 stride-2 conv, then three 3x3 convs); \
                     use at least 15 (the paper uses 84)",
                    self.image_size
                ),
            ));
        }
        positive("frame_stack", self.frame_stack)?;
        positive("num_concepts", self.num_concepts)?;
        positive("action_dim", self.action_dim)?;
        positive("num_filters", self.num_filters)?;
        positive("feature_dim", self.feature_dim)?;
        positive("hidden_dim", self.hidden_dim)?;
        finite_positive("lr", self.lr)?;
        finite_positive("adam_eps", self.adam_eps)?;
        if !(self.critic_target_tau > 0.0 && self.critic_target_tau <= 1.0) {
            return Err(Error::config(
                "critic_target_tau",
                format!("must be in (0, 1], got {}", self.critic_target_tau),
            ));
        }
        if self.update_every_steps == 0 {
            return Err(Error::config("update_every_steps", "must be at least 1"));
        }
        self.schedule()?;
        finite_non_negative("stddev_clip", self.stddev_clip)?;

        let components = self.method.components();
        if components.positive_embedding {
            let cde = &self.cde;
            finite_non_negative("cde.alpha", cde.alpha)?;
            finite_non_negative("cde.beta", cde.beta)?;
            finite_non_negative("cde.gamma", cde.gamma)?;
            positive("cde.embedding_dim", cde.embedding_dim)?;
            if !(cde.mask_threshold > 0.0 && cde.mask_threshold < 1.0) {
                return Err(Error::config(
                    "cde.mask_threshold",
                    format!("must be in (0, 1), got {}", cde.mask_threshold),
                ));
            }
            let pixels = (self.image_size * self.image_size) as u64;
            if u64::from(cde.eps) > pixels {
                return Err(Error::config(
                    "cde.eps",
                    format!(
                        "is {} pixels, more than a {}x{} frame holds, so no concept could ever be \
                         visible",
                        cde.eps, self.image_size, self.image_size
                    ),
                ));
            }
        }
        if components.pixel_reward {
            finite_non_negative("pixel_reward.coef", self.pixel_reward.coef)?;
        }
        if components.drnd {
            let drnd = &self.drnd;
            if drnd.num_targets < 2 {
                return Err(Error::config(
                    "drnd.num_targets",
                    format!(
                        "is {}; DRND's second term needs the spread of at least 2 targets",
                        drnd.num_targets
                    ),
                ));
            }
            if !(0.0..=1.0).contains(&drnd.alpha) {
                return Err(Error::config("drnd.alpha", format!("must be in [0, 1], got {}", drnd.alpha)));
            }
            positive("drnd.output_dim", drnd.output_dim)?;
            finite_positive("drnd.lr", drnd.lr)?;
            if !(drnd.update_proportion > 0.0 && drnd.update_proportion <= 1.0) {
                return Err(Error::config(
                    "drnd.update_proportion",
                    format!("must be in (0, 1], got {}", drnd.update_proportion),
                ));
            }
            finite_positive("drnd.obs_clip", drnd.obs_clip)?;
            finite_non_negative("drnd.coef", drnd.coef)?;
            if drnd_sizes(self.image_size).is_none() {
                return Err(Error::config(
                    "image_size",
                    format!(
                        "is {}, too small for DRND's Atari convs (8x8/4, 4x4/2, 3x3/1); DRND needs \
                         at least 36",
                        self.image_size
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Sides of the DrQ-v2 encoder's maps for an input side: `[in, after conv1, .., after conv4]`.
pub(crate) fn encoder_sizes(image_size: usize) -> Option<[usize; 5]> {
    let s1 = conv_out(image_size, 3, 2)?;
    let s2 = conv_out(s1, 3, 1)?;
    let s3 = conv_out(s2, 3, 1)?;
    let s4 = conv_out(s3, 3, 1)?;
    Some([image_size, s1, s2, s3, s4])
}

/// Sides of DRND's Atari conv stack: `[in, after k8s4, after k4s2, after k3s1]` (84: 20, 9, 7).
pub(crate) fn drnd_sizes(image_size: usize) -> Option<[usize; 4]> {
    let s1 = conv_out(image_size, 8, 4)?;
    let s2 = conv_out(s1, 4, 2)?;
    let s3 = conv_out(s2, 3, 1)?;
    Some([image_size, s1, s2, s3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_size_geometry_matches_drqv2() {
        let config = AgentConfig::for_method(Method::Rgb);
        assert_eq!(encoder_sizes(84), Some([84, 41, 39, 37, 35]));
        assert_eq!(config.repr_dim(), 39200);
        assert_eq!(config.input_channels(), 9);
        assert_eq!(AgentConfig::for_method(Method::Rgbm).input_channels(), 12);
        assert_eq!(drnd_sizes(84), Some([84, 20, 9, 7]));
    }

    #[test]
    fn defaults_validate_for_every_method() {
        for method in Method::ALL {
            AgentConfig::for_method(method).validate().unwrap();
            assert_eq!(method.name().parse::<Method>().unwrap(), method);
        }
    }

    #[test]
    fn ablation_rows_follow_the_paper_table() {
        let row = |m: Method| {
            let c = m.components();
            (c.positive_embedding, c.negative_embedding, c.reconstruction_reward, c.pixel_reward)
        };
        assert_eq!(row(Method::CdeRow1), (true, true, true, true));
        assert_eq!(row(Method::CdeRow2), (true, true, false, true));
        assert_eq!(row(Method::CdeRow3), (true, false, false, true));
        assert_eq!(row(Method::CdeRow4), (true, false, true, false));
        assert_eq!(row(Method::CdeRow5), (true, true, false, false));
        assert_eq!(row(Method::Cde), (true, true, true, false));
    }

    #[test]
    fn errors_name_the_field() {
        let mut config = AgentConfig { image_size: 12, ..AgentConfig::default() };
        let message = config.validate().unwrap_err().to_string();
        assert!(message.contains("`image_size`"), "{message}");

        config = AgentConfig { stddev_schedule: "linear(1,2)".into(), ..AgentConfig::default() };
        assert!(config.validate().unwrap_err().to_string().contains("`stddev_schedule`"));

        config = AgentConfig::for_method(Method::RgbDrnd);
        config.drnd.num_targets = 1;
        assert!(config.validate().unwrap_err().to_string().contains("`drnd.num_targets`"));

        config = AgentConfig::for_method(Method::RgbDrnd);
        config.image_size = 32;
        assert!(config.validate().unwrap_err().to_string().contains("DRND"));

        let err = AgentConfig::from_json(r#"{ "cde": { "epsilon": 3 } }"#).unwrap_err();
        assert!(err.to_string().contains("epsilon"), "{err}");
        assert!("rgbd".parse::<Method>().unwrap_err().to_string().contains("rgbm-drnd"));
    }

    #[test]
    fn config_round_trips_through_json() {
        let mut config = AgentConfig::for_method(Method::RgbmDrnd);
        config.cde.gate_source_eval = GateSource::Given;
        config.cde.gate_source_train = GateSource::Clean;
        let text = serde_json::to_string_pretty(&config).unwrap();
        assert!(text.contains("\"rgbm-drnd\"") && text.contains("\"clean\""));
        assert_eq!(AgentConfig::from_json(&text).unwrap(), config);
    }

    #[test]
    fn gate_sources_and_eps_parse_and_are_checked() {
        assert_eq!(CdeConfig::default().eps, 20);
        for source in [GateSource::Given, GateSource::Clean, GateSource::Predicted] {
            let text = format!(r#"{{ "cde": {{ "gate_source_train": "{source}", "gate_source_eval": "{source}" }} }}"#);
            let config = AgentConfig::from_json(&text).unwrap();
            assert_eq!((config.cde.gate_source_train, config.cde.gate_source_eval), (source, source));
        }
        let err = AgentConfig::from_json(r#"{ "cde": { "gate_source_train": "noisy" } }"#).unwrap_err().to_string();
        assert!(err.contains("noisy") && err.contains("`given`, `clean`, `predicted`"), "{err}");
        let err = AgentConfig::from_json(r#"{ "cde": { "eps": 7057 } }"#).unwrap_err().to_string();
        assert!(err.contains("`cde.eps`") && err.contains("84x84"), "{err}");
    }
}
