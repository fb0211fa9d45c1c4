//! [`Policy`]: the acting part of a checkpoint, for running a trained agent outside training.
//!
//! It reads only what the deterministic action needs from a checkpoint directory written by
//! [`crate::Agent::save`]: the manifest's config and, from [`crate::WEIGHTS_FILE`], the encoder, the
//! actor and, for the CDE variants, the concept head and the mask decoder (the decoder's
//! predicted mask is the gate p at evaluation). The critic, its target, the optimizer file,
//! the random streams and every exploration method's state stay on disk.

use std::path::Path;

use burn::tensor::Device;

use crate::agent::{ActingNetworks, acting_given_counts, network_input, upload};
use crate::checkpoint::{at_file, read_weights};
use crate::checks::{check_acting_inputs, check_observations};
use crate::concept::{ConceptModel, Gate};
use crate::config::{AgentConfig, GateSource};
use crate::drqv2::{Actor, Encoder, Features};
use crate::error::Result;
use crate::init::LayerInit;
use crate::rng::{stream, streams};

/// A trained agent's deterministic policy: frames in, DrQ-v2's action mean out, with no replay,
/// optimizer, critic or exploration state.
///
/// [`Policy::act`] gives what [`crate::Agent::act`] with `eval_mode = true` gives for the same
/// checkpoint, bit for bit: the same networks and the same code path, the gate p of the CDE
/// variants from `cde.gate_source_eval` (by default the decoder's predicted mask, so no masks
/// are needed). RGBM reads the given masks as input channels, so they are an input there.
///
/// ```no_run
/// use cde_agents::{DeviceKind, Policy, burn_device};
///
/// let policy = Policy::load("runs/microwave__cde__1__0/checkpoints/step_300000/agent", &burn_device(DeviceKind::Flex)?)?;
/// let frames = vec![0u8; 9 * 84 * 84]; // [3K, H, W], oldest frame first
/// let action = policy.act(&frames, None, None)?;
/// assert_eq!(action.len(), policy.config().action_dim);
/// # Ok::<(), cde_agents::Error>(())
/// ```
#[derive(Debug)]
pub struct Policy {
    config: AgentConfig,
    /// Where the networks live (without autodiff).
    device: Device,
    encoder: Encoder,
    concept: Option<ConceptModel>,
    actor: Actor,
}

impl Policy {
    /// Loads the acting networks of the checkpoint in `dir` (the directory [`crate::Agent::save`]
    /// wrote: `agent.json` and `model.safetensors`; `optimizer.safetensors` is not read) onto
    /// `device`.
    ///
    /// # Errors
    /// A missing or unreadable manifest, an invalid config, a damaged weights file (as
    /// [`crate::Agent::load`] detects it), or weights that lack a tensor of the acting networks
    /// or have another shape; the error names the file.
    pub fn load(dir: impl AsRef<Path>, device: &Device) -> Result<Policy> {
        let dir = dir.as_ref();
        let (config, mut record) = read_weights(dir)?;
        let device = device.clone().without_autodiff();
        // The initial values are overwritten below; drawing them as the agent does keeps one
        // constructor for the networks.
        let mut rng = stream(0, streams::INIT);
        let ActingNetworks { encoder, concept, actor, .. } = ActingNetworks::init(&config, &mut LayerInit { rng: &mut rng, device: &device });
        let weights = dir.join(crate::WEIGHTS_FILE);
        let at_weights = |e| at_file(e, &weights);
        let encoder = record.take_module("encoder", encoder).map_err(at_weights)?;
        let actor = record.take_module("actor", actor).map_err(at_weights)?;
        let concept = match concept {
            Some(ConceptModel { head, decoder }) => Some(ConceptModel {
                head: record.take_module("cde.head", head).map_err(at_weights)?,
                decoder: record.take_module("cde.decoder", decoder).map_err(at_weights)?,
            }),
            None => None,
        };
        Ok(Policy { config, device, encoder, concept, actor })
    }

    /// The config of the agent that was saved.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// Where the gate p comes from (`cde.gate_source_eval`), `None` for methods without a
    /// concept head: `given` needs the masks, `clean` the clean pixel counts, `predicted`
    /// neither.
    pub fn gate_source(&self) -> Option<GateSource> {
        self.concept.is_some().then_some(self.config.cde.gate_source_eval)
    }

    /// The deterministic action for one observation: `obs` is `[3K, H, W]` (oldest frame first),
    /// `masks` the given masks `[K, C, H, W]` where the method reads them (RGBM always; CDE when
    /// [`Policy::gate_source`] is `given`), `clean_counts` each concept's ground-truth pixel count
    /// in the newest frame `[C]` when it is `clean`. Returns `[A]`, in (-1, 1).
    ///
    /// # Errors
    /// Wrong buffer sizes, or masks or clean counts missing where the method needs them.
    pub fn act(&self, obs: &[u8], masks: Option<&[u8]>, clean_counts: Option<&[u32]>) -> Result<Vec<f32>> {
        self.act_batch(obs, masks, clean_counts, 1)
    }

    /// [`Policy::act`] for `count` observations at once (`[N, 3K, H, W]`, masks
    /// `[N, K, C, H, W]`, clean counts `[N, C]`); returns `[N, A]` row-major.
    ///
    /// # Errors
    /// As [`Policy::act`].
    pub fn act_batch(&self, obs: &[u8], masks: Option<&[u8]>, clean_counts: Option<&[u32]>, count: usize) -> Result<Vec<f32>> {
        let config = &self.config;
        check_observations(config, obs, masks, count)?;
        let source = self.gate_source();
        check_acting_inputs(config, source, masks, clean_counts, count, true)?;
        let given_counts = acting_given_counts(config, source, masks, count);
        let size = config.image_size;
        let input = upload(network_input(config, obs, masks, count), [count, config.input_channels(), size, size], &self.device);
        let repr = self.encoder.forward(input);
        let concept = self.concept.as_ref().map(|model| {
            let embeddings = model.head.forward(repr.clone());
            model.concept(&embeddings, Gate::acting(source, &given_counts, clean_counts), &config.cde, &self.device)
        });
        let mu = self.actor.forward(&Features { repr, concept });
        Ok(mu.into_data().try_to_vec().expect("f32 actions"))
    }
}
