//! CDE's concept model inside the agent (paper, Algorithm 1, the `Update` function): the
//! visibility gate p, the concept embedding c = p·c+ + (1-p)·c-, the mask decoder's BCE
//! L_recons with its gradient, and the optimizer steps of the head and the decoder. The loss the
//! critic update back-propagates, L = α·L_critic + β·L_recons, is [`crate::cde::cde_loss`].
//!
//! The gate lives here alone: [`Gate`] says whose pixels are counted (the given mask, the clean
//! ground-truth count, or the decoder's own prediction) for updates ([`Gate::training`]) and for
//! acting ([`Gate::acting`]), and [`ConceptModel::concept`] turns it into p and mixes c.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Gradients, Tensor, TensorData};

use crate::adam::Adam;
use crate::cde::{self, ConceptEmbeddings, ConceptHead, MaskDecoder};
use crate::config::{CdeConfig, GateSource};

/// The concept head and mask decoder of the CDE variants.
#[derive(Clone, Debug)]
pub(crate) struct ConceptModel {
    pub(crate) head: ConceptHead,
    pub(crate) decoder: MaskDecoder,
}

/// Where the gate p comes from in one forward pass.
pub(crate) enum Gate<'a> {
    /// Pixel counts of the newest frame's masks `[N, C]`: of the given masks (`given`), counted
    /// on the unshifted frame, or of the ground truth (`clean`).
    Counts(&'a [u32]),
    /// The decoder's own prediction.
    Predicted,
}

impl<'a> Gate<'a> {
    /// The gate of one side of a replay batch in an update (`cde.gate_source_train`):
    /// `given_counts` are the pixel counts of the newest frame's given masks on the unshifted
    /// frame `[B, C]` (as acting counts them), `clean_counts` its clean counts `[B, C]`.
    pub(crate) fn training(source: GateSource, given_counts: &'a [u32], clean_counts: &'a [u32]) -> Gate<'a> {
        match source {
            GateSource::Given => Gate::Counts(given_counts),
            GateSource::Clean => Gate::Counts(clean_counts),
            GateSource::Predicted => Gate::Predicted,
        }
    }

    /// The gate when acting with `source` (`Agent::gate_source`): the given masks' counts, the
    /// clean counts when they were passed, else the prediction.
    pub(crate) fn acting(source: Option<GateSource>, given_counts: &'a [u32], clean_counts: Option<&'a [u32]>) -> Gate<'a> {
        match (source, clean_counts) {
            (Some(GateSource::Given), _) => Gate::Counts(given_counts),
            (Some(GateSource::Clean), Some(counts)) => Gate::Counts(counts),
            _ => Gate::Predicted,
        }
    }
}

/// L_recons of one update's `obs`: per sample (no autodiff: for the exploration methods and the
/// metrics), and as it enters the graph.
pub(crate) struct Reconstruction {
    /// BCE of the predicted masks against the given (shifted) masks, `[B]`.
    pub(crate) per_sample: Tensor<1>,
    /// Stands for L_recons in the graph: `sum(hidden · dL_recons/dhidden)` at the decoder's hidden
    /// map, so its gradient there is L_recons' own, and one `backward()` carries it through the
    /// decoder's first layer, c+, the head and the encoder. (The transposed convs after that map
    /// run outside the graph, `decoder_grad.rs`.)
    pub(crate) surrogate: Tensor<1>,
    /// dL_recons/dW of the transposed convs, written out by `decoder_grad.rs`.
    deconv_grads: GradientsParams,
}

/// What the concept model adds to the features of `obs` in an update.
pub(crate) struct TrainPass {
    /// c = p·c+ + (1-p)·c-, `[B, concept_dim]`, in the graph.
    pub(crate) c: Tensor<2>,
    pub(crate) reconstruction: Reconstruction,
    /// The batch mean of p (the fraction of concepts visible), for the metrics.
    pub(crate) visible: Tensor<1>,
}

impl ConceptModel {
    /// The concept model on `obs`'s features `repr` (`[B, repr_dim]`, an autodiff leaf) in an
    /// update: c with gradient, and L_recons of the decoder's masks from c+ against `masks`, the
    /// newest frame's given masks `[B, C, H, W]` as 0/1.
    pub(crate) fn train_pass(&self, repr: Tensor<2>, masks: Tensor<4>, gate: Gate<'_>, cde: &CdeConfig, device: &Device) -> TrainPass {
        let concepts = masks.dims()[1];
        let embeddings = self.head.forward(repr);
        // m_pred = MP(c+), L_recons = BCE(m_pred, A(m)).
        let hidden = self.decoder.hidden(embeddings.c_plus.clone());
        let (logits, tape) = self.decoder.deconvs_taped(hidden.clone(), concepts);
        let per_sample = cde::bce_per_sample(logits.clone(), masks.clone());
        let (deconv_grads, grad_hidden) = self.decoder.deconvs_backward(tape, cde::bce_gradient(logits, masks));
        let surrogate = hidden.mul(Tensor::from_inner(grad_hidden)).sum();
        let p = self.gate(gate, &embeddings, cde, device);
        TrainPass {
            visible: p.clone().mean(),
            c: cde::mix(&embeddings, Tensor::from_inner(p)),
            reconstruction: Reconstruction { per_sample, surrogate, deconv_grads },
        }
    }

    /// c = p·c+ + (1-p)·c- of `embeddings` computed without gradient (`next_obs` in an update,
    /// acting), on `device`.
    pub(crate) fn concept(&self, embeddings: &ConceptEmbeddings, gate: Gate<'_>, cde: &CdeConfig, device: &Device) -> Tensor<2> {
        let p = self.gate(gate, embeddings, cde, device);
        cde::mix(embeddings, p)
    }

    /// p = 1[#pixels >= eps] as a `[N, C]` tensor on `device` (no autodiff): from pixel counts,
    /// or from the decoder's logits on c+.
    fn gate(&self, gate: Gate<'_>, embeddings: &ConceptEmbeddings, cde: &CdeConfig, device: &Device) -> Tensor<2> {
        let [count, concepts, _] = embeddings.c_plus.dims();
        match gate {
            Gate::Counts(counts) => {
                Tensor::from_data(TensorData::new(cde::gate_from_counts(counts, cde.eps), [count, concepts]), device)
            }
            Gate::Predicted => {
                let logits = self.decoder.valid().forward(embeddings.c_plus.clone().detach().inner());
                cde::gate_from_logits(logits, cde.mask_threshold, cde.eps).to_device(device)
            }
        }
    }

    /// "Update ... E_θ and MP_φ using L_total": the head's step with the encoder's optimizer
    /// (DrQ-v2's `encoder_opt`) and the decoder's with its own, from the update's gradients plus
    /// β times the transposed convs' written-out ones.
    pub(crate) fn step(
        &mut self,
        grads: &mut Gradients,
        reconstruction: Reconstruction,
        beta: f64,
        encoder_opt: &mut Adam,
        decoder_opt: &mut Adam,
    ) {
        let mut head_grads = GradientsParams::from_module(grads, &self.head);
        self.head = encoder_opt.step("concept_head", self.head.clone(), &mut head_grads);
        let mut decoder_grads = GradientsParams::from_module(grads, &self.decoder);
        self.decoder.move_deconv_gradients(reconstruction.deconv_grads, &mut decoder_grads, beta);
        self.decoder = decoder_opt.step("decoder", self.decoder.clone(), &mut decoder_grads);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_counts_the_source_it_is_told_to() {
        let (given, clean) = ([3u32, 40], [25u32, 0]);
        assert!(matches!(Gate::training(GateSource::Given, &given, &clean), Gate::Counts(c) if c == given));
        assert!(matches!(Gate::training(GateSource::Clean, &given, &clean), Gate::Counts(c) if c == clean));
        assert!(matches!(Gate::training(GateSource::Predicted, &given, &clean), Gate::Predicted));
        // Acting: the clean counts only when they were passed; no concept head means no counts.
        assert!(matches!(Gate::acting(Some(GateSource::Given), &given, None), Gate::Counts(c) if c == given));
        assert!(matches!(Gate::acting(Some(GateSource::Clean), &given, Some(&clean)), Gate::Counts(c) if c == clean));
        assert!(matches!(Gate::acting(Some(GateSource::Clean), &given, None), Gate::Predicted));
        assert!(matches!(Gate::acting(None, &given, Some(&clean)), Gate::Predicted));
    }
}
