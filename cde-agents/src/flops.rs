//! The arithmetic of one learner update, counted from the config: multiply-adds times 2 of every
//! conv, transposed conv and linear layer that [`crate::Agent::update`] runs, forward and
//! backward, so a timing can be read as GFLOP per second against the machine's peak.
//!
//! # What is counted
//! A layer's forward is `2 · in · out` FLOPs per sample (a conv: `2 · C_out · C_in·k·k · H'·W'`,
//! a transposed conv the same as the conv it is the adjoint of); its backward is a weight gradient
//! of the same size and, where the gradient must reach its input, an input gradient of the same
//! size again. Element-wise work (biases, ReLU, LayerNorm, tanh, the losses, the random shift) and
//! the Adam steps are left out: they grow with the activations or the parameters, not with their
//! product, and are under 1 % of an update at the paper's sizes.
//!
//! The passes are those of `update_critic` and `update_actor` (agent.rs), counted as the algorithm
//! needs them: the encoder on `obs` (taped) and `next_obs` (no gradient), the encoder's backward
//! with no input gradient for the pixels, the target critic and actor on `next_obs`, the critic
//! forward and backward, and the actor's step, which reads detached features and differentiates
//! the frozen critic only towards the action. DRND's networks are not counted
//! ([`update_flops`] returns `None` for its methods).

use crate::config::{AgentConfig, ConceptHeadKind, ConceptInput, GateSource, RewardFrame, encoder_sizes};

/// FLOPs of one update at one batch size, by part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UpdateFlops {
    /// The encoder's convs: two forwards (`obs`, `next_obs`) and one backward.
    pub encoder: u64,
    /// The 39200 -> `feature_dim` trunks (the actor's and critics', or CDE's concept head's) and
    /// the concept head's context layer.
    pub trunks: u64,
    /// The policy and Q MLPs.
    pub heads: u64,
    /// CDE's mask decoder (its first linear layer and the four transposed convs).
    pub decoder: u64,
}

impl UpdateFlops {
    /// All of it.
    pub fn total(&self) -> u64 {
        self.encoder + self.trunks + self.heads + self.decoder
    }
}

/// Multiply-adds per sample of a valid conv with a square kernel, `C_out · C_in·k·k · H'·W'`.
fn conv_macs(c_in: usize, c_out: usize, kernel: usize, out_side: usize) -> u64 {
    (c_out * c_in * kernel * kernel * out_side * out_side) as u64
}

/// Multiply-adds per sample of a linear layer.
fn linear_macs(d_in: usize, d_out: usize) -> u64 {
    (d_in * d_out) as u64
}

/// Multiply-adds per sample of an MLP of linear layers `widths[0] -> widths[1] -> ...`.
fn mlp_macs(widths: &[usize]) -> u64 {
    widths.windows(2).map(|w| linear_macs(w[0], w[1])).sum()
}

/// The FLOPs of one [`crate::Agent::update`] of `config` at `batch`, or `None` for the DRND
/// methods (whose networks this count leaves out) and for an image size the encoder does not
/// admit.
pub fn update_flops(config: &AgentConfig, batch: usize) -> Option<UpdateFlops> {
    let components = config.method.components();
    if components.drnd {
        return None;
    }
    let [_, s1, s2, s3, s4] = encoder_sizes(config.image_size)?;
    let f = config.num_filters;
    let (b, a, repr) = (batch as u64, config.action_dim, config.repr_dim());

    // The encoder: conv1 (C_in -> F, stride 2), then three F -> F convs.
    let encoder_layers =
        [conv_macs(config.input_channels(), f, 3, s1), conv_macs(f, f, 3, s2), conv_macs(f, f, 3, s3), conv_macs(f, f, 3, s4)];
    let encoder_forward: u64 = encoder_layers.iter().sum();
    // Weight gradients of all four, input gradients of all but the first (pixels take none).
    let encoder_backward = encoder_forward + encoder_layers[1..].iter().sum::<u64>();
    let encoder = 2 * encoder_forward + encoder_backward;

    // The actor's and critic's inputs: their own trunk's output, c, or both.
    let concept = components.positive_embedding;
    let (own_trunk, concept_dim) = match (concept, config.cde.input) {
        (false, _) => (true, 0),
        (true, ConceptInput::Concept) => (false, config.concept_dim()),
        (true, ConceptInput::TrunkAndConcept) => (true, config.concept_dim()),
    };
    let head_in = if own_trunk { config.feature_dim } else { 0 } + concept_dim;
    let trunk = if own_trunk { linear_macs(repr, config.feature_dim) } else { 0 };
    let policy = mlp_macs(&[head_in, config.hidden_dim, config.hidden_dim, a]);
    let q = 2 * mlp_macs(&[head_in + a, config.hidden_dim, config.hidden_dim, 1]);

    // update_critic: actor and target critic on next_obs (forward), the critic on obs (forward,
    // weight and input gradients: the input gradient feeds the encoder's backward).
    // update_actor: actor forward, weight and input gradients (the trunk's weight gradient only:
    // its input is detached), the frozen critic forward and its input gradient towards the action.
    let mut trunks = trunk * (2 + 3 + 3);
    let heads = policy * (1 + 3) + q * (1 + 3 + 2);

    let mut decoder = 0;
    if concept {
        let m = config.cde.embedding_dim;
        let per_concept = if components.negative_embedding { 2 } else { 1 };
        let context_out = config.num_concepts * per_concept * m;
        // The head on obs (forward, weight and input gradients) and on next_obs (forward).
        let head = match config.cde.head {
            ConceptHeadKind::Trunk => linear_macs(repr, config.feature_dim) + linear_macs(config.feature_dim, context_out),
            ConceptHeadKind::Cem => linear_macs(repr, context_out),
        };
        trunks += head * (3 + 1);
        // The decoder per concept: Linear(m -> F·S·S), then the adjoints of conv4..conv2 and of
        // conv1 with one output channel; forward, weight and input gradients on obs.
        let decoder_forward = linear_macs(m, f * s4 * s4)
            + conv_macs(f, f, 3, s4)
            + conv_macs(f, f, 3, s3)
            + conv_macs(f, f, 3, s2)
            + conv_macs(1, f, 3, s1);
        let mut passes = 3;
        if config.cde.gate_source_train == GateSource::Predicted {
            passes += 2; // the gate's prediction on obs and on next_obs
        }
        if components.reconstruction_reward && config.cde.reward_frame == RewardFrame::NextObs {
            passes += 1; // L_recons of next_obs for the reward
        }
        decoder = decoder_forward * passes * config.num_concepts as u64;
    }
    let flops = |macs: u64| 2 * macs * b;
    Some(UpdateFlops { encoder: flops(encoder), trunks: flops(trunks), heads: flops(heads), decoder: flops(decoder) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Method;

    /// One conv and one linear layer by hand: DrQ-v2's first conv (9 -> 32 channels, 3x3, stride
    /// 2, 84 -> 41) does 32 · 81 · 41² multiply-adds per sample; its 39200 -> 50 trunk 39200 · 50.
    #[test]
    fn one_conv_and_one_linear_by_hand() {
        assert_eq!(conv_macs(9, 32, 3, 41), 32 * 9 * 9 * 1681);
        assert_eq!(conv_macs(9, 32, 3, 41), 4_357_152);
        assert_eq!(linear_macs(39200, 50), 1_960_000);
        assert_eq!(mlp_macs(&[50, 1024, 1024, 4]), 50 * 1024 + 1024 * 1024 + 1024 * 4);
    }

    /// RGB at the paper's sizes, summed by hand: encoder forward 4 357 152 + 9216 · (39² + 37² +
    /// 35²) multiply-adds per sample, run twice forward and once backward (the same again for the
    /// weight gradients, without conv1's for the input gradient); eight passes of the trunk; the
    /// policy four times and the two Q MLPs six times.
    #[test]
    fn rgb_update_by_hand() {
        let config = AgentConfig::for_method(Method::Rgb);
        let forward: u64 = 4_357_152 + 9216 * (1521 + 1369 + 1225);
        let encoder = 2 * forward + forward + (forward - 4_357_152);
        let policy: u64 = 50 * 1024 + 1024 * 1024 + 1024 * 4;
        let q: u64 = 2 * (54 * 1024 + 1024 * 1024 + 1024);
        let per_sample = encoder + 8 * 1_960_000 + 4 * policy + 6 * q;
        let flops = update_flops(&config, 64).unwrap();
        assert_eq!(flops.total(), 2 * 64 * per_sample);
        assert_eq!(flops.decoder, 0);
        // 396 MFLOP per sample (83 % of it the encoder), 25.4 GFLOP at batch 64.
        let per_sample_mflop = flops.total() as f64 / 64.0 / 1e6;
        assert!((396.0..396.5).contains(&per_sample_mflop), "{per_sample_mflop}");
        assert_eq!(update_flops(&config, 256).unwrap().total(), 4 * flops.total());
    }

    /// CDE has no trunk in its actor and critic; its concept head's trunk runs on obs (three times)
    /// and next_obs, and the decoder (forward, both gradients) on obs.
    #[test]
    fn cde_adds_the_decoder_and_moves_the_trunk() {
        let rgb = update_flops(&AgentConfig::for_method(Method::Rgb), 1).unwrap();
        let cde = update_flops(&AgentConfig::for_method(Method::Cde), 1).unwrap();
        assert_eq!(cde.encoder, rgb.encoder);
        assert_eq!(cde.trunks, 2 * 4 * (1_960_000 + 50 * 100));
        let decoder_forward: u64 = 50 * 39200 + 9216 * (1225 + 1369 + 1521) + 32 * 9 * 1681;
        assert_eq!(cde.decoder, 2 * 3 * decoder_forward);
        // RGBM: only conv1 sees more channels (12).
        let rgbm = update_flops(&AgentConfig::for_method(Method::Rgbm), 1).unwrap();
        assert_eq!(rgbm.encoder - rgb.encoder, 2 * 3 * 32 * 9 * 3 * 1681);
        assert!(update_flops(&AgentConfig::for_method(Method::RgbDrnd), 1).is_none());
    }
}
