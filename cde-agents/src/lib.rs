//! The learning side of CDE-rs: DrQ-v2, Concept-Driven Exploration and every baseline and
//! ablation of the paper, on Burn 0.22, with one code path for the CPU (`flex`) and the GPU
//! (`wgpu`): the run config's [`DeviceKind`] is a run-time value, and [`burn_device`] turns it into
//! a Burn device.
//!
//! [`Agent`] is DrQ-v2 (facebookresearch/drqv2: encoder, actor, double-Q critic, EMA target,
//! truncated-normal exploration with a schedule, n-step targets from the replay, its three Adams
//! and a fourth for CDE's mask decoder). The
//! [`Method`] in its [`AgentConfig`] adds the rest: RGBM's mask channels, CDE's concept head (c+
//! and c- per concept, gated by the mask's visibility p, feeding actor and critic) with its mask
//! decoder and L = α·L_critic + β·L_recons, and the intrinsic rewards. Those rewards all go through
//! one extension point, the [`Exploration`] trait: CDE's reconstruction reward
//! ([`ReconstructionReward`]), [`Drnd`] and the pixel-count [`PixelReward`] are implemented with
//! it, and `xtask/examples/train_rnd.rs` adds plain RND from outside the crates and trains it. Checkpoints ([`Agent::save`],
//! [`Agent::load`]) hold networks, optimizer states, counters and random streams; the weights are a
//! safetensors file that `safetensors.torch.load_file` opens (`checkpoint.rs` names them).
//! [`Policy`] loads only the acting part of a checkpoint (encoder, actor, CDE's concept head and
//! decoder) and gives the deterministic action, as `Agent::act` with `eval_mode = true` does.
//!
//! **Reading the update.** [`Agent::update`] is DrQ-v2's: `update_critic`, `update_actor`, the
//! target critic's EMA (`agent.rs`). In `update_critic`, CDE's concept model adds c to the
//! features and L_recons to the loss (`concept.rs`: the gate p, c = p·c+ + (1-p)·c-, the
//! decoder's BCE and its gradient, the head's and decoder's steps), the objective is
//! [`cde_loss`], L_total = α·L_critic + β·L_recons, and the exploration methods' rewards and
//! losses come from one loop (`exploration/mod.rs`).
//!
//! This crate never samples replay batches, steps environments or writes logs: `cde-core` owns
//! the replay buffer (its `Batch` arrives shifted and with the n-step return), `xtask` the loop.
//!
//! ```no_run
//! use cde_agents::{Agent, AgentConfig, DeviceKind, Method, burn_device};
//! # fn sample() -> cde_core::Batch { unimplemented!() }
//!
//! let mut agent = Agent::new(AgentConfig::for_method(Method::Cde), &burn_device(DeviceKind::Flex)?, 1)?;
//! for step in 2000..2010 {
//!     if agent.should_update(step) {
//!         let batch = sample(); // ReplayBuffer::sample(256, true, &mut rng)
//!         let metrics = agent.update(&batch, step)?;
//!         println!("{:?}", metrics.get("critic_loss"));
//!     }
//! }
//! agent.save("run/checkpoint")?;
//! # Ok::<(), cde_agents::Error>(())
//! ```

mod adam;
mod agent;
mod cde;
mod checkpoint;
mod checks;
mod concept;
mod config;
mod cpu_conv;
mod decoder_grad;
mod device;
mod drqv2;
mod encoder_grad;
mod error;
mod exploration;
mod flops;
mod init;
mod metrics;
mod params;
mod policy;
mod record;
mod rng;
#[cfg(test)]
mod test_support;

/// The Burn this crate is built on, for exploration methods written outside it.
pub use burn;

pub use adam::{Adam, AdamConfig};
pub use agent::Agent;
pub use checkpoint::{MANIFEST_FILE, OPTIMIZER_FILE, WEIGHTS_FILE, tensors_crc32c};
pub use cde::{ConceptEmbeddings, MaskDecoder, bce_per_sample, cde_loss, gate_from_counts, gate_from_logits, mix};
pub use config::{
    AgentConfig, BeforeFirstUpdate, CdeConfig, Components, ConceptHeadKind, ConceptInput, DrndConfig, DrndInput,
    GateSource, IntrinsicTiming, Method, PixelRewardConfig, RewardFrame,
};
pub use cde_core::DeviceKind;
pub use device::{burn_device, simd_level};
pub use drqv2::{ACTION_BOUND, Encoder, EncoderConfig, Features, actor_loss, critic_loss, sample_action, td_target};
pub use encoder_grad::EncoderTape;
pub use error::{Error, Result};
pub use exploration::{
    CollectionInput, Drnd, Exploration, ExplorationInput, ExplorationOutput, PixelReward, ReconstructionLoss,
    ReconstructionReward, drnd_bonus,
};
pub use flops::{UpdateFlops, update_flops};
pub use init::orthogonal;
pub use metrics::{Metrics, names};
pub use params::{HostTensor, soft_update};
pub use policy::Policy;
pub use record::StateRecord;
pub use rng::RngState;
