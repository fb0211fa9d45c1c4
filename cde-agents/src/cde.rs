//! CDE's concept head and mask decoder, beside DrQ-v2 and in the same order: the head that turns
//! encoder features into a positive embedding c+ (object present) and a negative one c- (object
//! absent) per concept, the hard visibility gate p, the mix c = p·c+ + (1-p)·c-, and the decoder
//! that reconstructs the concept's mask from c+ alone (paper §"Concept-Driven Exploration"; the
//! head after CEM, mateoespinosa/cem `cem/models/cem.py`).

use burn::module::Module;
use burn::nn::Linear;
use burn::nn::conv::ConvTranspose2d;
use burn::tensor::{Device, Tensor};
use burn::tensor::activation::relu;

use crate::config::ConceptHeadKind;
use crate::drqv2::Trunk;
use crate::error::{Error, Result};
use crate::init::{LayerInit, RELU_GAIN};

/// CEM's LeakyReLU slope (PyTorch's default).
const LEAKY_SLOPE: f64 = 0.01;

/// Sizes of the [`ConceptHead`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConceptHeadConfig {
    /// Width of the encoder output.
    pub repr_dim: usize,
    /// Number of concepts C.
    pub num_concepts: usize,
    /// Size m of each embedding.
    pub embedding_dim: usize,
    /// Whether c- exists (NE); without it the head produces c+ only.
    pub negative_embedding: bool,
    /// The layers.
    pub kind: ConceptHeadKind,
    /// Trunk width for [`ConceptHeadKind::Trunk`] (`feature_dim`).
    pub trunk_dim: usize,
}

impl ConceptHeadConfig {
    fn embeddings_per_concept(&self) -> usize {
        if self.negative_embedding { 2 } else { 1 }
    }

    pub(crate) fn init(&self, init: &mut LayerInit) -> ConceptHead {
        let out = self.num_concepts * self.embeddings_per_concept() * self.embedding_dim;
        let (trunk, context) = match self.kind {
            ConceptHeadKind::Cem => (None, init.linear(self.repr_dim, out, 1.0)),
            ConceptHeadKind::Trunk => {
                (Some(Trunk::init(init, self.repr_dim, self.trunk_dim)), init.linear(self.trunk_dim, out, 1.0))
            }
        };
        ConceptHead {
            trunk,
            context,
            num_concepts: self.num_concepts,
            embedding_dim: self.embedding_dim,
            negative_embedding: self.negative_embedding,
            leaky: self.kind == ConceptHeadKind::Cem,
        }
    }
}

/// The two embeddings of every concept, before the gate.
#[derive(Clone, Debug)]
pub struct ConceptEmbeddings {
    /// c+ `[B, C, m]`: the concept is present.
    pub c_plus: Tensor<3>,
    /// c- `[B, C, m]`: the concept is absent (`None` in the rows without NE).
    pub c_minus: Option<Tensor<3>>,
}

/// CEM's context generator for every concept at once: one Linear whose output columns are the
/// concepts' separate blocks (equivalent to one Linear per concept), split into c+ and c-.
#[derive(Module, Debug)]
pub struct ConceptHead {
    trunk: Option<Trunk>,
    context: Linear,
    #[module(skip)]
    num_concepts: usize,
    #[module(skip)]
    embedding_dim: usize,
    #[module(skip)]
    negative_embedding: bool,
    #[module(skip)]
    leaky: bool,
}

impl ConceptHead {
    /// # Shapes
    /// - `repr`: `[B, repr_dim]`
    /// - output: c+ and c-, each `[B, C, m]`
    pub fn forward(&self, repr: Tensor<2>) -> ConceptEmbeddings {
        let h = match &self.trunk {
            Some(trunk) => trunk.forward(repr),
            None => repr,
        };
        let mut x = self.context.forward(h);
        if self.leaky {
            x = burn::tensor::activation::leaky_relu(x, LEAKY_SLOPE);
        }
        let [batch, _] = x.dims();
        let (c, m) = (self.num_concepts, self.embedding_dim);
        if self.negative_embedding {
            // Per concept: [c+ (m), c- (m)], CEM's split of the 2m context.
            let x = x.reshape([batch, c, 2, m]);
            let c_plus = x.clone().narrow(2, 0, 1).reshape([batch, c, m]);
            let c_minus = x.narrow(2, 1, 1).reshape([batch, c, m]);
            ConceptEmbeddings { c_plus, c_minus: Some(c_minus) }
        } else {
            ConceptEmbeddings { c_plus: x.reshape([batch, c, m]), c_minus: None }
        }
    }
}

/// The concept embedding the actor and critic read: per concept c = p·c+ + (1-p)·c- (paper
/// eq. 2, CEM's mixing with p given instead of predicted), concatenated over concepts. Without
/// c- (rows 3 and 4 of the ablation) it is c+ whatever p says.
///
/// # Shapes
/// - `p`: `[B, C]` of 0 or 1
/// - output: `[B, C * m]`
pub fn mix(embeddings: &ConceptEmbeddings, p: Tensor<2>) -> Tensor<2> {
    let [batch, concepts, m] = embeddings.c_plus.dims();
    let c_plus = embeddings.c_plus.clone();
    let c = match &embeddings.c_minus {
        Some(c_minus) => {
            let p = p.unsqueeze_dim::<3>(2);
            let one_minus_p = p.clone().neg().add_scalar(1.0);
            p * c_plus + one_minus_p * c_minus.clone()
        }
        None => c_plus,
    };
    c.reshape([batch, concepts * m])
}

/// The hard gate from pixel counts: p = 1 when at least `eps` pixels are on (paper eq. 3).
pub fn gate_from_counts(counts: &[u32], eps: u32) -> Vec<f32> {
    counts.iter().map(|&count| if count >= eps { 1.0 } else { 0.0 }).collect()
}

/// Sizes of the [`MaskDecoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaskDecoderConfig {
    /// Size m of c+.
    pub embedding_dim: usize,
    /// Channels of the transposed convs (the encoder's `num_filters`).
    pub num_filters: usize,
    /// Sides of the encoder's maps, `[in, conv1, conv2, conv3, conv4]` (84, 41, 39, 37, 35).
    pub encoder_sizes: [usize; 5],
}

impl MaskDecoderConfig {
    /// SAC-AE's pixel decoder mirrored on the DrQ-v2 encoder: Linear(m -> F·S·S), ReLU, three
    /// ConvT(F -> F, 3x3), ReLU, then ConvT(F -> 1, 3x3, stride 2) with the output padding that
    /// lands exactly on the frame size (1 at 84).
    pub(crate) fn init(&self, init: &mut LayerInit) -> MaskDecoder {
        let [size, s1, _, _, s4] = self.encoder_sizes;
        let f = self.num_filters;
        let fc = init.linear(self.embedding_dim, f * s4 * s4, 1.0);
        let mut deconvs = Vec::new();
        for _ in 0..3 {
            deconvs.push(init.conv_transpose2d(f, f, 3, 1, 0, RELU_GAIN));
        }
        // (s1 - 1) * 2 + 3 + padding_out = size.
        let padding_out = size - (2 * s1 + 1);
        deconvs.push(init.conv_transpose2d(f, 1, 3, 2, padding_out, RELU_GAIN));
        MaskDecoder { fc, deconvs, num_filters: f, side: s4 }
    }
}

/// Reconstructs one concept's mask (as logits) from its c+; shared by all concepts.
#[derive(Module, Debug)]
pub struct MaskDecoder {
    fc: Linear,
    pub(crate) deconvs: Vec<ConvTranspose2d>,
    #[module(skip)]
    num_filters: usize,
    #[module(skip)]
    side: usize,
}

impl MaskDecoder {
    /// A freshly initialised decoder from c+ (`embedding_dim`) to `image_size` x `image_size`
    /// logits, with `num_filters` channels, drawn from `seed`: what the benchmarks time.
    ///
    /// # Errors
    /// An image size the encoder geometry does not admit (below 15).
    pub fn new(embedding_dim: usize, num_filters: usize, image_size: usize, device: &Device, seed: u64) -> Result<MaskDecoder> {
        let encoder_sizes = crate::config::encoder_sizes(image_size)
            .ok_or_else(|| Error::config("image_size", format!("is {image_size}; the decoder needs at least 15")))?;
        let mut rng = crate::rng::stream(seed, crate::rng::streams::INIT);
        Ok(MaskDecoderConfig { embedding_dim, num_filters, encoder_sizes }.init(&mut LayerInit { rng: &mut rng, device }))
    }

    /// # Shapes
    /// - `c_plus`: `[B, C, m]`
    /// - output: mask logits `[B, C, H, W]`
    ///
    /// Differentiable by Burn's autodiff. A decoder without autodiff on the flex device (the
    /// `valid()` copy) runs its transposed convs on the CPU kernels of `cpu_conv` instead; the
    /// update differentiates them by hand (`decoder_grad.rs`).
    pub fn forward(&self, c_plus: Tensor<3>) -> Tensor<4> {
        let [batch, concepts, _] = c_plus.dims();
        let hidden = self.hidden(c_plus);
        let x = match self.deconvs_cpu_inference(&hidden) {
            Some(x) => x,
            None => self.deconvs_forward(hidden),
        };
        let [_, _, height, width] = x.dims();
        x.reshape([batch, concepts, height, width])
    }

    /// The first layer: Linear(m -> F·S·S) and ReLU, as the maps the transposed convs read.
    ///
    /// # Shapes
    /// - `c_plus`: `[B, C, m]`
    /// - output: `[B*C, F, S, S]`
    pub(crate) fn hidden(&self, c_plus: Tensor<3>) -> Tensor<4> {
        let [batch, concepts, m] = c_plus.dims();
        let x = relu(self.fc.forward(c_plus.reshape([batch * concepts, m])));
        x.reshape([batch * concepts, self.num_filters, self.side, self.side])
    }
}

/// Binary cross-entropy of sigmoid(logits) against a {0, 1} target, averaged over concepts and
/// pixels per sample, in the stable form max(l, 0) - l·y + log(1 + exp(-|l|)).
///
/// # Shapes
/// - `logits`, `target`: `[B, C, H, W]`
/// - output: `[B]`
pub fn bce_per_sample(logits: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let [batch, concepts, height, width] = logits.dims();
    let softplus_neg_abs = logits.clone().abs().neg().exp().log1p();
    let loss = relu(logits.clone()) - logits * target + softplus_neg_abs;
    loss.reshape([batch, concepts * height * width]).mean_dim(1).reshape([batch])
}

/// The gradient of the batch mean of [`bce_per_sample`] with respect to the logits, in closed
/// form: `(sigmoid(l) - y) / (B·C·H·W)`. The update uses it to start the decoder's hand-written
/// backward (`decoder_grad.rs`).
///
/// # Shapes
/// - `logits`, `target`: `[B, C, H, W]`
/// - output: `[B, C, H, W]`
pub fn bce_gradient(logits: Tensor<4>, target: Tensor<4>) -> Tensor<4> {
    let count = logits.dims().iter().product::<usize>() as f64;
    burn::tensor::activation::sigmoid(logits).sub(target).div_scalar(count)
}

/// CDE's objective (paper, Sec. "Concept-Driven Representation" and Algorithm 1):
/// L_total = α·L_critic + β·L_recons. The update back-propagates it with the reconstruction's
/// graph stand-in for L_recons (`concept.rs`, `Reconstruction::surrogate`) and reports it with
/// the BCE itself (`cde/total_loss`).
pub fn cde_loss(alpha: f64, critic_loss: Tensor<1>, beta: f64, recons_loss: Tensor<1>) -> Tensor<1> {
    critic_loss.mul_scalar(alpha).add(recons_loss.mul_scalar(beta))
}

/// The gate from predicted masks: p = 1 when at least `eps` pixels have
/// sigmoid(logit) > `threshold`.
///
/// # Shapes
/// - `logits`: `[B, C, H, W]`
/// - output: `[B, C]` of 0 or 1
pub fn gate_from_logits(logits: Tensor<4>, threshold: f64, eps: u32) -> Tensor<2> {
    let [batch, concepts, height, width] = logits.dims();
    let logit_threshold = (threshold / (1.0 - threshold)).ln();
    let on = logits.greater_elem(logit_threshold).float();
    let counts = on.reshape([batch, concepts, height * width]).sum_dim(2).reshape([batch, concepts]);
    counts.greater_equal_elem(f64::from(eps) - 0.5).float()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::values;
    use burn::tensor::{Device, TensorData};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;


    fn head(negative: bool, kind: ConceptHeadKind, device: &Device) -> ConceptHead {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut init = LayerInit { rng: &mut rng, device };
        ConceptHeadConfig { repr_dim: 12, num_concepts: 2, embedding_dim: 3, negative_embedding: negative, kind, trunk_dim: 5 }
            .init(&mut init)
    }

    #[test]
    fn gate_selects_c_plus_or_c_minus() {
        let device = Device::flex();
        let head = head(true, ConceptHeadKind::Cem, &device);
        let repr = Tensor::<2>::from_data(TensorData::new((0..24).map(|i| i as f32 * 0.1).collect::<Vec<_>>(), [2, 12]), &device);
        let emb = head.forward(repr);
        assert_eq!(emb.c_plus.dims(), [2, 2, 3]);
        let ones = Tensor::<2>::ones([2, 2], &device);
        let zeros = Tensor::<2>::zeros([2, 2], &device);
        assert_eq!(values(mix(&emb, ones)), values(emb.c_plus.clone().reshape([2, 6])));
        assert_eq!(values(mix(&emb, zeros)), values(emb.c_minus.clone().unwrap().reshape([2, 6])));
        // Per concept: sample 0 sees concept 0 only, sample 1 concept 1 only.
        let p = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0, 0.0, 1.0], [2, 2]), &device);
        let mixed = values(mix(&emb, p));
        let plus = values(emb.c_plus.clone());
        let minus = values(emb.c_minus.clone().unwrap());
        assert_eq!(&mixed[0..3], &plus[0..3]);
        assert_eq!(&mixed[3..6], &minus[3..6]);
        assert_eq!(&mixed[6..9], &minus[6..9]);
        assert_eq!(&mixed[9..12], &plus[9..12]);
    }

    #[test]
    fn without_negative_embedding_the_gate_is_ignored() {
        let device = Device::flex();
        let head = head(false, ConceptHeadKind::Trunk, &device);
        let emb = head.forward(Tensor::<2>::ones([2, 12], &device));
        assert!(emb.c_minus.is_none());
        let zeros = Tensor::<2>::zeros([2, 2], &device);
        assert_eq!(values(mix(&emb, zeros)), values(emb.c_plus.reshape([2, 6])));
    }

    #[test]
    fn decoder_gradients_reach_c_plus_only() {
        let device = Device::flex().autodiff();
        let head = head(true, ConceptHeadKind::Cem, &device);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut init = LayerInit { rng: &mut rng, device: &device };
        let sizes = crate::config::encoder_sizes(20).unwrap();
        let decoder = MaskDecoderConfig { embedding_dim: 3, num_filters: 4, encoder_sizes: sizes }.init(&mut init);
        let repr = Tensor::<2>::from_data(TensorData::new((0..24).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(), [2, 12]), &device);
        let emb = head.forward(repr);
        let c_plus = emb.c_plus.clone().detach().require_grad();
        let c_minus = emb.c_minus.clone().unwrap().detach().require_grad();
        let logits = decoder.forward(c_plus.clone());
        assert_eq!(logits.dims(), [2, 2, 20, 20]);
        let target = Tensor::<4>::ones([2, 2, 20, 20], &device);
        // The reconstruction loss only; c- joins the graph through a zero-weight term so that
        // "no gradient" means zero, not absent.
        let loss = bce_per_sample(logits, target).mean() + c_minus.clone().sum().mul_scalar(0.0);
        let grads = loss.backward();
        let g_plus = values(c_plus.grad(&grads).unwrap());
        let g_minus = values(c_minus.grad(&grads).unwrap());
        assert!(g_plus.iter().any(|g| g.abs() > 0.0));
        assert!(g_minus.iter().all(|g| *g == 0.0));
    }

    #[test]
    fn full_size_decoder_lands_on_84() {
        let device = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut init = LayerInit { rng: &mut rng, device: &device };
        let sizes = crate::config::encoder_sizes(84).unwrap();
        let decoder = MaskDecoderConfig { embedding_dim: 50, num_filters: 32, encoder_sizes: sizes }.init(&mut init);
        assert_eq!(decoder.forward(Tensor::<3>::zeros([1, 1, 50], &device)).dims(), [1, 1, 84, 84]);
        // An odd frame size needs no output padding.
        let sizes = crate::config::encoder_sizes(63).unwrap();
        let decoder = MaskDecoderConfig { embedding_dim: 2, num_filters: 2, encoder_sizes: sizes }.init(&mut init);
        assert_eq!(decoder.forward(Tensor::<3>::zeros([1, 1, 2], &device)).dims(), [1, 1, 63, 63]);
    }

    #[test]
    fn bce_and_gates_by_hand() {
        let device = Device::flex();
        let logits = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 2.0, -3.0, 10.0], [1, 1, 2, 2]), &device);
        let target = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 0.0, 0.0, 1.0], [1, 1, 2, 2]), &device);
        let by_hand: f64 = [(0.0f64, 1.0f64), (2.0, 0.0), (-3.0, 0.0), (10.0, 1.0)]
            .iter()
            .map(|&(l, y)| {
                let p = 1.0 / (1.0 + (-l).exp());
                -(y * p.ln() + (1.0 - y) * (1.0 - p).ln())
            })
            .sum::<f64>()
            / 4.0;
        let got = values(bce_per_sample(logits.clone(), target))[0];
        assert!((f64::from(got) - by_hand).abs() < 1e-5, "{got} vs {by_hand}");
        // sigmoid > 0.5 at logits 2 and 10: 2 pixels.
        assert_eq!(values(gate_from_logits(logits.clone(), 0.5, 2)), vec![1.0]);
        assert_eq!(values(gate_from_logits(logits, 0.5, 3)), vec![0.0]);
        assert_eq!(gate_from_counts(&[19, 20, 0, 400], 20), vec![0.0, 1.0, 0.0, 1.0]);
    }
}
