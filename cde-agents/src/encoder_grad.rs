//! The encoder's backward pass, written out by hand so that the conv weight gradient is one
//! matrix product per layer.
//!
//! # Why
//! Burn 0.22's autodiff computes a conv's weight gradient with the backend's
//! `conv2d_weight_backward`; burn-flex keeps the generic default, which runs it as *another
//! convolution* whose kernel is the whole output map (39x39 for DrQ-v2's second conv) over the
//! batch-as-channels input. Its im2col has 9 columns, so the product is 32 skinny GEMMs of width 9:
//! on the CPU the weight gradient cost 2.3-3.1x the forward pass (cde-bench `encoder_layers`).
//! Written as `grad_W = sum_b cols(x_b) grad_out_b^T` with `cols` the 9 shifted taps of the input
//! (im2col), it is well-shaped batched GEMMs, like PyTorch's CPU kernel.
//!
//! Two implementations of the same math, chosen by where the encoder's weights live:
//! - on the flex (CPU) device, `cpu_conv`: im2col and one GEMM per sample on plain slices, forward
//!   and backward, parallel over the batch;
//! - on any other device (wgpu), Burn tensor ops: the weight gradient as batched GEMMs over
//!   shifted slices (for the stride-1 convs each tap is a contiguous slice of the flattened input,
//!   so no im2col matrix is built), the input gradient as Burn's `conv_transpose2d`.
//!
//! The rest of the update (trunks, heads, CDE's concept model) stays on Burn's autodiff: the agent
//! cuts the graph at the encoder output (`Tensor::from_inner(repr).require_grad()`), reads that
//! leaf's gradient after `backward()` and hands it to [`Encoder::backward`].
//! `tests::matches_autodiff` checks both implementations against Burn's autodiff.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::module::conv_transpose2d;
use burn::tensor::ops::{ConvTransposeOptions, PadMode};
use burn::tensor::{Slice, Tensor, TensorData};

use crate::cpu_conv::{self, ConvGeometry};
use crate::device::on_flex;
use crate::drqv2::Encoder;

/// What [`Encoder::backward`] needs from the forward pass: the input of every conv and the output
/// of the last one (`activations[l]` is conv `l`'s input, `activations[l + 1]` its ReLU output),
/// all without autodiff.
#[derive(Clone, Debug)]
pub struct EncoderTape {
    activations: Activations,
}

#[derive(Clone, Debug)]
enum Activations {
    /// Burn tensors (every device but flex).
    Tensors(Vec<Tensor<4>>),
    /// Plain channels-last `[B, H, W, C]` floats for `cpu_conv` (flex), with each conv's geometry.
    Cpu { values: Vec<Vec<f32>>, geometries: Vec<ConvGeometry> },
}

impl Encoder {
    /// [`Encoder::forward`] without Burn's autodiff, keeping the activations for
    /// [`Encoder::backward`]. `obs` and the output have no autodiff association whatever the
    /// encoder's device.
    pub fn forward_taped(&self, obs: Tensor<4>) -> (Tensor<2>, EncoderTape) {
        if let Some(geometries) = self.cpu_geometries(obs.dims()) {
            let (output, values) = self.forward_cpu(obs, &geometries, true);
            return (output, EncoderTape { activations: Activations::Cpu { values, geometries } });
        }
        let encoder = self.valid();
        let mut x = Encoder::normalise(obs.inner());
        let mut activations = Vec::with_capacity(encoder.convs.len() + 1);
        for conv in &encoder.convs {
            activations.push(x.clone());
            x = relu(conv.forward(x));
        }
        let [batch, channels, height, width] = x.dims();
        activations.push(x.clone());
        (x.reshape([batch, channels * height * width]), EncoderTape { activations: Activations::Tensors(activations) })
    }

    /// The gradients of the encoder's parameters given the gradient of the loss with respect to
    /// its output (`[B, repr_dim]`, as [`Encoder::forward_taped`] returned it), keyed by parameter
    /// id as Burn's `GradientsParams::from_module` would give them.
    pub fn backward(&self, tape: EncoderTape, grad_output: Tensor<2>) -> GradientsParams {
        match tape.activations {
            Activations::Tensors(activations) => self.backward_tensors(activations, grad_output),
            Activations::Cpu { values, geometries } => self.backward_cpu(values, &geometries, grad_output),
        }
    }

    /// The geometry of every conv when the weights live on the flex device and every conv is one
    /// `cpu_conv` handles; `None` sends the caller to Burn's tensor ops.
    fn cpu_geometries(&self, [_, channels, mut height, mut width]: [usize; 4]) -> Option<Vec<ConvGeometry>> {
        if !on_flex(&self.convs.first()?.weight.val().device()) {
            return None;
        }
        let mut c_in = channels;
        let mut geometries = Vec::with_capacity(self.convs.len());
        for conv in &self.convs {
            let [c_out, weight_c_in, kernel, kernel_w] = conv.weight.dims();
            let plain = conv.groups == 1 && conv.dilation == [1, 1] && matches!(conv.padding, PaddingConfig2d::Valid);
            if !plain || kernel != kernel_w || conv.stride[0] != conv.stride[1] || weight_c_in != c_in || height < kernel || width < kernel {
                return None;
            }
            let geometry = ConvGeometry { c_in, c_out, in_h: height, in_w: width, kernel, stride: conv.stride[0] };
            (c_in, height, width) = (c_out, geometry.out_h(), geometry.out_w());
            geometries.push(geometry);
        }
        Some(geometries)
    }

    /// The flex forward: `[B, repr_dim]` on the flex device, and (when `keep`) every conv's input
    /// plus the last output as plain channels-last floats.
    fn forward_cpu(&self, obs: Tensor<4>, geometries: &[ConvGeometry], keep: bool) -> (Tensor<2>, Vec<Vec<f32>>) {
        let batch = obs.dims()[0];
        let device = obs.device().without_autodiff();
        let mut x: Vec<f32> = floats(obs.inner().into_data());
        Encoder::normalise_in_place(&mut x);
        // The convs run channels-last (`cpu_conv::forward_relu`); the features leave in PyTorch's
        // channel-major order.
        let first = geometries[0];
        x = cpu_conv::transpose_channels(&x, first.c_in, first.in_h * first.in_w, true);
        let mut kept = Vec::with_capacity(if keep { geometries.len() + 1 } else { 0 });
        for (conv, &geometry) in self.convs.iter().zip(geometries) {
            let weight = floats(conv.weight.val().inner().into_data());
            let bias = conv.bias.as_ref().map(|b| floats(b.val().inner().into_data()));
            let y = cpu_conv::forward_relu(geometry, &x, &weight, bias.as_deref());
            if keep {
                kept.push(x);
            }
            x = y;
        }
        let repr_dim = x.len() / batch;
        let last = geometries[geometries.len() - 1];
        let features = cpu_conv::transpose_channels(&x, last.c_out, last.out_h() * last.out_w(), false);
        if keep {
            kept.push(x);
        }
        (Tensor::from_data(TensorData::new(features, [batch, repr_dim]), &device), kept)
    }

    fn backward_cpu(&self, activations: Vec<Vec<f32>>, geometries: &[ConvGeometry], grad_output: Tensor<2>) -> GradientsParams {
        let mut grads = GradientsParams::new();
        let last = geometries[geometries.len() - 1];
        let grad = floats(grad_output.inner().into_data());
        let mut grad = cpu_conv::transpose_channels(&grad, last.c_out, last.out_h() * last.out_w(), true);
        for (index, conv) in self.convs.iter().enumerate().rev() {
            let geometry = geometries[index];
            let device = conv.weight.val().device().without_autodiff();
            let weight = floats(conv.weight.val().inner().into_data());
            let (d_weight, d_bias, d_input) =
                cpu_conv::backward_relu(geometry, &activations[index], &activations[index + 1], &grad, &weight, index > 0);
            let weight_dims: [usize; 4] = conv.weight.dims();
            grads.register(conv.weight.id, Tensor::<4>::from_data(TensorData::new(d_weight, weight_dims), &device));
            if let Some(bias) = &conv.bias {
                grads.register(bias.id, Tensor::<1>::from_data(TensorData::new(d_bias, [geometry.c_out]), &device));
            }
            match d_input {
                Some(d_input) => grad = d_input,
                None => break, // the pixels need no gradient
            }
        }
        grads
    }

    fn backward_tensors(&self, activations: Vec<Tensor<4>>, grad_output: Tensor<2>) -> GradientsParams {
        let mut grads = GradientsParams::new();
        let last = activations.last().expect("a tape holds the output");
        let mut grad = grad_output.inner().reshape(last.dims());
        for (index, conv) in self.convs.iter().enumerate().rev() {
            let input = &activations[index];
            let output = &activations[index + 1];
            // ReLU: no gradient where the output is 0 (PyTorch's threshold_backward).
            let grad_pre = grad.mask_fill(output.clone().lower_equal_elem(0.0), 0.0);
            let weight = conv.weight.val().inner();
            let [c_out, _, kernel_h, kernel_w] = weight.dims();
            if let Some(bias) = &conv.bias {
                grads.register(bias.id, grad_pre.clone().sum_dims_squeeze::<1, usize>(&[0, 2, 3]));
            }
            grads.register(conv.weight.id, weight_gradient(input, &grad_pre, [kernel_h, kernel_w], conv.stride));
            if index == 0 {
                break; // the pixels need no gradient
            }
            let [_, _, in_h, in_w] = input.dims();
            let [_, _, out_h, out_w] = grad_pre.dims();
            let padding_out = [
                in_h - ((out_h - 1) * conv.stride[0] + kernel_h),
                in_w - ((out_w - 1) * conv.stride[1] + kernel_w),
            ];
            debug_assert_eq!(c_out, grad_pre.dims()[1]);
            let options = ConvTransposeOptions::new(conv.stride, [0, 0], padding_out, conv.dilation, conv.groups);
            grad = conv_transpose2d(grad_pre, weight, None, options);
        }
        grads
    }

    /// The inference forward on the flex device through `cpu_conv` (no graph: only for an encoder
    /// whose weights carry no autodiff, such as `encoder.valid()`); `None` elsewhere.
    pub(crate) fn forward_cpu_inference(&self, obs: &Tensor<4>) -> Option<Tensor<2>> {
        if self.convs.first()?.weight.val().is_autodiff() || obs.is_autodiff() {
            return None;
        }
        let geometries = self.cpu_geometries(obs.dims())?;
        Some(self.forward_cpu(obs.clone(), &geometries, false).0)
    }
}

/// A float tensor's values (f32 on every device the agent uses).
pub(crate) fn floats(data: TensorData) -> Vec<f32> {
    data.try_into_vec::<f32>().expect("f32 tensor")
}

/// `dL/dW` of a valid (unpadded, undilated, ungrouped) conv: `[C_out, C_in, kh, kw]` from its input
/// `[B, C_in, H, W]` and the gradient at its (pre-activation) output `[B, C_out, H', W']`:
/// `dW[o, c, i, j] = sum_b sum_(y, x) g[b, o, y, x] * input[b, c, s*y + i, s*x + j]`.
fn weight_gradient(input: &Tensor<4>, grad: &Tensor<4>, kernel: [usize; 2], stride: [usize; 2]) -> Tensor<4> {
    if stride == [1, 1] { weight_gradient_unit_stride(input, grad, kernel) } else { weight_gradient_im2col(input, grad, kernel, stride) }
}

/// Stride 1, without im2col. With the gradient padded to the input's width `W` and both maps
/// flattened, output position `q = y*W + x` reads input position `q + i*W + j` for tap (i, j), so
/// each tap's input is one *contiguous* range of the flattened input: `dW[.., i, j]` is one batched
/// GEMM `[C_out, len] x [len, C_in]` on a plain slice (the padded columns hold zero gradient and
/// contribute nothing). About 3x faster than building the im2col matrix on burn-flex.
fn weight_gradient_unit_stride(input: &Tensor<4>, grad: &Tensor<4>, kernel: [usize; 2]) -> Tensor<4> {
    let [batch, c_in, height, width] = input.dims();
    let [_, c_out, out_h, out_w] = grad.dims();
    // The last row's padding is never read: every range ends at or before H*W.
    let len = out_h * width - (width - out_w);
    let grad = grad
        .clone()
        .pad([(0, 0), (0, 0), (0, 0), (0, width - out_w)], PadMode::Constant(0.0))
        .reshape([batch, c_out, out_h * width])
        .slice([Slice::full(), Slice::full(), Slice::from(0..len)]);
    let input = input.clone().reshape([batch, c_in, height * width]);
    let mut taps = Vec::with_capacity(kernel[0] * kernel[1]);
    for i in 0..kernel[0] {
        for j in 0..kernel[1] {
            let offset = i * width + j;
            let shifted = input.clone().slice([Slice::full(), Slice::full(), Slice::from(offset..offset + len)]);
            // [B, C_out, len] x [B, len, C_in], summed over the batch.
            taps.push(grad.clone().matmul(shifted.swap_dims(1, 2)).sum_dim(0).reshape([c_out, c_in, 1]));
        }
    }
    Tensor::cat(taps, 2).reshape([c_out, c_in, kernel[0], kernel[1]])
}

/// Any stride: `cols[b, (c, i, j), p] = x[b, c, s*p_y + i, s*p_x + j]` (im2col, from the kh*kw
/// strided taps), then `sum_b cols_b grad_b^T`, a batched GEMM of `[C_in*kh*kw, H'W'] x [H'W',
/// C_out]`. Used for DrQ-v2's first conv (stride 2, 9 input channels, so the matrix is small).
fn weight_gradient_im2col(input: &Tensor<4>, grad: &Tensor<4>, kernel: [usize; 2], stride: [usize; 2]) -> Tensor<4> {
    let [batch, c_in, _, _] = input.dims();
    let [_, c_out, out_h, out_w] = grad.dims();
    let mut taps = Vec::with_capacity(kernel[0] * kernel[1]);
    for i in 0..kernel[0] {
        for j in 0..kernel[1] {
            let rows = Slice::new(i as isize, Some((i + stride[0] * (out_h - 1) + 1) as isize), stride[0] as isize);
            let cols = Slice::new(j as isize, Some((j + stride[1] * (out_w - 1) + 1) as isize), stride[1] as isize);
            taps.push(input.clone().slice([Slice::full(), Slice::full(), rows, cols]));
        }
    }
    let taps_per_channel = kernel[0] * kernel[1];
    let cols: Tensor<3> = Tensor::stack::<5>(taps, 2).reshape([batch, c_in * taps_per_channel, out_h * out_w]);
    let grad_t = grad.clone().reshape([batch, c_out, out_h * out_w]).swap_dims(1, 2);
    // [B, C_in*k*k, C_out] summed over the batch, then to PyTorch's weight layout.
    let per_sample = cols.matmul(grad_t);
    per_sample.sum_dim(0).reshape([c_in * taps_per_channel, c_out]).transpose().reshape([c_out, c_in, kernel[0], kernel[1]])
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;

    use super::*;
    use crate::drqv2::EncoderConfig;
    use crate::test_support::{assert_gradients_match, devices_under_test, values};

    /// The hand-written backward equals Burn's autodiff on a small encoder with DrQ-v2's layer
    /// pattern (stride-2 first conv, odd sizes, so output padding is exercised), for a loss that
    /// weighs every output element differently: on flex (the `cpu_conv` kernels) and on wgpu
    /// (Burn's tensor ops).
    #[test]
    fn matches_autodiff() {
        for device in devices_under_test() {
            check_against_autodiff(device);
        }
    }

    fn check_against_autodiff(plain: Device) {
        let device = plain.clone().autodiff();
        let encoder = Encoder::new(EncoderConfig { input_channels: 6, num_filters: 5 }, &device, 3);
        let (batch, side) = (3usize, 21usize);
        let pixels: Vec<f32> = (0..batch * 6 * side * side).map(|i| ((i * 2654435761) >> 24) as u8 as f32).collect();
        let obs = Tensor::<4>::from_data(TensorData::new(pixels, [batch, 6, side, side]), &plain);

        let out = encoder.forward(Tensor::from_inner(obs.clone()));
        let [_, width] = out.dims();
        let weights: Vec<f32> = (0..batch * width).map(|i| ((i % 17) as f32 - 8.0) / 8.0).collect();
        let weights = Tensor::<2>::from_data(TensorData::new(weights, [batch, width]), &plain);
        let mut autodiff = out.clone().mul(Tensor::from_inner(weights.clone())).sum().backward();
        let mut expected = GradientsParams::from_module(&mut autodiff, &encoder);

        let (taped, tape) = encoder.forward_taped(obs.clone());
        assert_eq!(taped.dims(), [batch, width]);
        let inference = encoder.valid().forward(obs);
        for (name, features) in [("forward_taped", taped), ("valid().forward", inference)] {
            for (a, b) in values(out.clone().inner()).iter().zip(values(features)) {
                assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{plain:?}: {name} gives {b}, autodiff forward {a}");
            }
        }
        let mut got = encoder.backward(tape, weights.clone());
        assert_eq!(got.len(), expected.len());
        assert_gradients_match(&format!("{plain:?}"), &encoder, &mut expected, &mut got);
    }
}
