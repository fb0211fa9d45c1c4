//! The mask decoder's transposed convs outside the update's autodiff graph, with their backward
//! written out: CDE's counterpart of `encoder_grad.rs`.
//!
//! # Why
//! The decoder's four ConvTranspose2d (35 -> 37 -> 39 -> 41 -> 84, 32 channels) cost about as
//! much as the encoder, and burn-flex differentiates a transposed conv through its generic
//! kernels. On the flex device they run on `cpu_conv` (a transposed conv is the adjoint of a conv:
//! one GEMM and a col2im per sample forward; an im2col and two GEMMs backward).
//!
//! # How the update uses it
//! The decoder's first layer (Linear + ReLU, [`MaskDecoder::hidden`]) stays in the update's graph,
//! so the gradient reaches c+, the concept head and the encoder through Burn's autodiff as before.
//! The agent then
//! 1. runs [`MaskDecoder::deconvs_taped`] on that hidden map's value, getting plain logits;
//! 2. computes the BCE and its gradient with respect to the logits in closed form
//!    ([`crate::cde::bce_gradient`]);
//! 3. runs [`MaskDecoder::deconvs_backward`], getting the transposed convs' parameter gradients and
//!    the gradient at the hidden map;
//! 4. adds `sum(hidden * grad_hidden)` to the loss it back-propagates: a surrogate whose gradient
//!    with respect to `hidden` is exactly `grad_hidden`, so one `backward()` covers the rest.
//!
//! On any other device the same two functions run the transposed convs on Burn's autodiff, in a
//! graph of their own that starts at a detached copy of the hidden map.

use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};

use crate::cde::MaskDecoder;
use crate::cpu_conv::{self, ConvGeometry};
use crate::device::on_flex;
use crate::encoder_grad::floats;

/// What [`MaskDecoder::deconvs_backward`] needs from [`MaskDecoder::deconvs_taped`].
#[derive(Clone, Debug)]
pub struct DecoderTape {
    activations: Activations,
}

#[derive(Clone, Debug)]
enum Activations {
    /// Every device but flex: the detached hidden map (a leaf that requires its gradient) and
    /// the logits of the graph that starts at it.
    Graph { hidden: Tensor<4>, logits: Tensor<4> },
    /// flex: every transposed conv's input (the hidden map, then each ReLU output) as plain
    /// floats, the adjoint conv geometry of each, and the logits' shape.
    Cpu { values: Vec<Vec<f32>>, geometries: Vec<ConvGeometry>, dims: [usize; 4] },
}

impl MaskDecoder {
    /// The transposed convs on `hidden` (`[B*C, F, S, S]`, from [`MaskDecoder::hidden`]) without
    /// the caller's graph: mask logits `[B, C, H, W]` with no autodiff association, and the tape
    /// for [`MaskDecoder::deconvs_backward`]. The decoder must be on an autodiff device.
    pub(crate) fn deconvs_taped(&self, hidden: Tensor<4>, concepts: usize) -> (Tensor<4>, DecoderTape) {
        let [samples, _, side, _] = hidden.dims();
        let batch = samples / concepts;
        if let Some(geometries) = self.cpu_geometries(side) {
            let device = hidden.device().without_autodiff();
            let (logits, values) = self.deconvs_cpu(&geometries, floats(hidden.inner().into_data()), true);
            let last = geometries.last().expect("the decoder has transposed convs");
            let dims = [batch, concepts, last.in_h, last.in_w];
            let logits = Tensor::from_data(TensorData::new(logits, dims), &device);
            return (logits, DecoderTape { activations: Activations::Cpu { values, geometries, dims } });
        }
        let hidden = hidden.detach().require_grad();
        let logits = self.deconvs_forward(hidden.clone());
        let [_, _, height, width] = logits.dims();
        let logits = logits.reshape([batch, concepts, height, width]);
        (logits.clone().inner(), DecoderTape { activations: Activations::Graph { hidden, logits } })
    }

    /// The gradients of the transposed convs' parameters (keyed by parameter id, as
    /// `GradientsParams::from_module` gives them) and the gradient at the hidden map (`[B*C, F, S,
    /// S]`, no autodiff), given the gradient of the loss with respect to the logits.
    pub(crate) fn deconvs_backward(&self, tape: DecoderTape, grad_logits: Tensor<4>) -> (GradientsParams, Tensor<4>) {
        match tape.activations {
            Activations::Graph { hidden, logits } => {
                let mut grads = logits.mul(Tensor::from_inner(grad_logits)).sum().backward();
                let grad_hidden = hidden.grad(&grads).expect("the hidden map is a leaf of the decoder's graph");
                (GradientsParams::from_module(&mut grads, self), grad_hidden)
            }
            Activations::Cpu { values, geometries, dims } => {
                let device = grad_logits.device().without_autodiff();
                debug_assert_eq!(grad_logits.dims(), dims);
                let mut grads = GradientsParams::new();
                let mut grad = floats(grad_logits.inner().into_data());
                for (index, deconv) in self.deconvs.iter().enumerate().rev() {
                    let geometry = geometries[index];
                    let weight = floats(deconv.weight.val().inner().into_data());
                    let relu_output = (index + 1 < geometries.len()).then(|| &values[index + 1][..]);
                    let (d_weight, d_bias, d_input) = cpu_conv::transposed_backward(geometry, &values[index], relu_output, &grad, &weight);
                    let weight_dims: [usize; 4] = deconv.weight.dims();
                    grads.register(deconv.weight.id, Tensor::<4>::from_data(TensorData::new(d_weight, weight_dims), &device));
                    if let Some(bias) = &deconv.bias {
                        grads.register(bias.id, Tensor::<1>::from_data(TensorData::new(d_bias, [geometry.c_in]), &device));
                    }
                    grad = d_input;
                }
                let first = geometries[0];
                let hidden_dims = [dims[0] * dims[1], first.c_out, first.out_h(), first.out_w()];
                (grads, Tensor::from_data(TensorData::new(grad, hidden_dims), &device))
            }
        }
    }

    /// Moves the transposed convs' gradients out of `from` (what [`MaskDecoder::deconvs_backward`]
    /// returned) into `into` (the first layer's, from the update's graph), times `scale` (β, the
    /// weight of the loss they are the gradient of), so one optimizer step sees the whole decoder.
    pub(crate) fn move_deconv_gradients(&self, mut from: GradientsParams, into: &mut GradientsParams, scale: f64) {
        for deconv in &self.deconvs {
            if let Some(grad) = from.remove::<4>(deconv.weight.id) {
                into.register(deconv.weight.id, grad.mul_scalar(scale));
            }
            if let Some(bias) = &deconv.bias
                && let Some(grad) = from.remove::<1>(bias.id)
            {
                into.register(bias.id, grad.mul_scalar(scale));
            }
        }
    }

    /// The transposed convs with Burn's ops (ReLU between them, none after the last).
    pub(crate) fn deconvs_forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        let last = self.deconvs.len() - 1;
        for (i, deconv) in self.deconvs.iter().enumerate() {
            x = deconv.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }

    /// The transposed convs through `cpu_conv` for a decoder without autodiff on the flex device
    /// (the copy that predicts masks and scores next observations); `None` elsewhere.
    pub(crate) fn deconvs_cpu_inference(&self, hidden: &Tensor<4>) -> Option<Tensor<4>> {
        if self.deconvs.first()?.weight.val().is_autodiff() || hidden.is_autodiff() {
            return None;
        }
        let [samples, _, side, _] = hidden.dims();
        let geometries = self.cpu_geometries(side)?;
        let (logits, _) = self.deconvs_cpu(&geometries, floats(hidden.clone().into_data()), false);
        let last = geometries.last()?;
        Some(Tensor::from_data(TensorData::new(logits, [samples, last.c_in, last.in_h, last.in_w]), &hidden.device()))
    }

    /// The flex forward of the transposed convs from the hidden map's floats: the logits, and
    /// (when `keep`) every transposed conv's input, which is what the backward reads (the last
    /// layer has no ReLU, so its output is not kept).
    fn deconvs_cpu(&self, geometries: &[ConvGeometry], hidden: Vec<f32>, keep: bool) -> (Vec<f32>, Vec<Vec<f32>>) {
        let mut kept = Vec::with_capacity(if keep { geometries.len() } else { 0 });
        let mut x = hidden;
        for (index, (deconv, &geometry)) in self.deconvs.iter().zip(geometries).enumerate() {
            let weight = floats(deconv.weight.val().inner().into_data());
            let bias = deconv.bias.as_ref().map(|b| floats(b.val().inner().into_data()));
            let y = cpu_conv::transposed_forward(geometry, &x, &weight, bias.as_deref(), index + 1 < geometries.len());
            if keep {
                kept.push(x);
            }
            x = y;
        }
        (x, kept)
    }

    /// Each transposed conv as the adjoint of a conv geometry when the weights live on the flex
    /// device and every layer is one `cpu_conv` handles (no padding, dilation or groups, square
    /// kernel and stride, output padding below the stride); `None` sends the caller to Burn.
    fn cpu_geometries(&self, mut side: usize) -> Option<Vec<ConvGeometry>> {
        if !on_flex(&self.deconvs.first()?.weight.val().device()) {
            return None;
        }
        let mut geometries = Vec::with_capacity(self.deconvs.len());
        for deconv in &self.deconvs {
            let [c_in, c_out, kernel, kernel_w] = deconv.weight.dims();
            let [stride, stride_w] = deconv.stride;
            let plain = deconv.groups == 1 && deconv.dilation == [1, 1] && deconv.padding == [0, 0];
            let square = kernel == kernel_w && stride == stride_w && deconv.padding_out[0] == deconv.padding_out[1];
            if !plain || !square || deconv.padding_out[0] >= stride || side == 0 {
                return None;
            }
            let out = (side - 1) * stride + kernel + deconv.padding_out[0];
            let geometry = ConvGeometry { c_in: c_out, c_out: c_in, in_h: out, in_w: out, kernel, stride };
            debug_assert_eq!(geometry.out_h(), side);
            geometries.push(geometry);
            side = out;
        }
        Some(geometries)
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Module;

    use super::*;
    use crate::test_support::{assert_close_scaled, assert_gradients_match, devices_under_test, values};

    /// The taped transposed convs and their hand-written backward equal Burn's autodiff through
    /// the whole decoder (the gradient at c+ included), on flex (`cpu_conv`) and on wgpu (the
    /// decoder's own graph), and the inference forward gives the same logits.
    #[test]
    fn matches_autodiff() {
        for plain in devices_under_test() {
            let device = plain.clone().autodiff();
            let (batch, concepts, m, size) = (3, 2, 4, 21);
            let decoder = MaskDecoder::new(m, 5, size, &device, 9).unwrap();
            let c_plus: Vec<f32> = (0..batch * concepts * m).map(|i| ((i * 37 % 23) as f32 - 11.0) / 6.0).collect();
            let c_plus = Tensor::<3>::from_data(TensorData::new(c_plus, [batch, concepts, m]), &device).require_grad();
            let weights: Vec<f32> = (0..batch * concepts * size * size).map(|i| ((i % 13) as f32 - 6.0) / 6.0).collect();
            let weights = Tensor::<4>::from_data(TensorData::new(weights, [batch, concepts, size, size]), &plain);

            let logits = decoder.forward(c_plus.clone());
            let mut autodiff = logits.clone().mul(Tensor::from_inner(weights.clone())).sum().backward();
            let expected_c_plus = values(c_plus.grad(&autodiff).unwrap());
            let mut expected = GradientsParams::from_module(&mut autodiff, &decoder);

            let c_plus = c_plus.detach().require_grad();
            let hidden = decoder.hidden(c_plus.clone());
            let (taped, tape) = decoder.deconvs_taped(hidden.clone(), concepts);
            let inference = decoder.valid().forward(c_plus.clone().inner());
            for (name, got) in [("deconvs_taped", taped), ("valid().forward", inference)] {
                for (a, b) in values(logits.clone().inner()).iter().zip(values(got)) {
                    assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{plain:?}: {name} gives {b}, autodiff {a}");
                }
            }
            let (got, grad_hidden) = decoder.deconvs_backward(tape, weights);
            let mut rest = hidden.mul(Tensor::from_inner(grad_hidden)).sum().backward();
            let got_c_plus = values(c_plus.grad(&rest).unwrap());
            let fc_grads = GradientsParams::from_module(&mut rest, &decoder);
            let mut got = {
                let mut all = fc_grads;
                decoder.move_deconv_gradients(got, &mut all, 1.0);
                all
            };

            assert_close_scaled(&format!("{plain:?}, c+"), &expected_c_plus, &got_c_plus);
            assert_gradients_match(&format!("{plain:?}"), &decoder, &mut expected, &mut got);
        }
    }
}
