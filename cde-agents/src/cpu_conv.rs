//! The encoder's convolutions on the CPU, forward and backward, as plain slice code: im2col and one
//! GEMM per sample (the `gemm` crate burn-flex itself uses, with its AVX-512 kernels switched on),
//! parallel over the batch with rayon.
//!
//! # Why
//! The encoder is most of a DrQ-v2 update (4 convs over 9x84x84 frames, 21.6 GFLOP per forward
//! at batch 256, done for `obs` and `next_obs`, plus the backward). burn-flex's generic conv
//! runs the im2col over the whole batch at once, builds its conv gradients as further convs or
//! transposed convs with a scalar col2im, and allocates a fresh 55 MB tensor for every step in
//! between. Written for exactly this case (valid padding, square kernel, no dilation, no groups,
//! bias, ReLU fused) the forward is one `[C_out, C_in*k*k] x [C_in*k*k, H'W']` product per sample
//! whose im2col matrix (1.5 MB) stays in cache, and the backward per sample is the weight
//! gradient `g cols^T`, the column gradient `W^T g` and a col2im.
//!
//! The math is Burn's own: [`crate::drqv2::Encoder`] uses these kernels on the flex device and
//! Burn's tensor ops on every other device, and `encoder_grad::tests` checks both against Burn's
//! autodiff.
//!
//! # Determinism
//! Every sample's work is single-threaded and the weight gradient is summed per fixed chunk of
//! [`CHUNK`] samples, then over the chunks in order: the result does not depend on the number of
//! threads or on how rayon schedules them.

use gemm::Parallelism;
use rayon::prelude::*;

/// Samples whose weight gradients one task sums before the ordered reduction over tasks.
const CHUNK: usize = 8;

/// One valid conv (no padding, no dilation, one group) with a square kernel, on `[C_in, H, W]`
/// samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    pub c_in: usize,
    pub c_out: usize,
    pub in_h: usize,
    pub in_w: usize,
    pub kernel: usize,
    pub stride: usize,
}

impl ConvGeometry {
    pub fn out_h(&self) -> usize {
        (self.in_h - self.kernel) / self.stride + 1
    }

    pub fn out_w(&self) -> usize {
        (self.in_w - self.kernel) / self.stride + 1
    }

    /// Floats of one input sample.
    pub fn in_len(&self) -> usize {
        self.c_in * self.in_h * self.in_w
    }

    /// Output positions per channel (`P`).
    fn positions(&self) -> usize {
        self.out_h() * self.out_w()
    }

    /// Row pitch of the im2col matrix: `P` rounded up to 16 floats (one AVX-512 register). With a
    /// column-major view whose rows are a multiple of the register width, the `gemm` crate reads
    /// the im2col matrix in place instead of packing a copy of it first (gemm-common's
    /// `do_prepack_lhs`); the padding columns stay 0.
    fn cols_pitch(&self) -> usize {
        self.positions().next_multiple_of(16)
    }

    /// Floats of one output sample.
    pub fn out_len(&self) -> usize {
        self.c_out * self.positions()
    }

    /// Rows of the im2col matrix (`K = C_in * k * k`, PyTorch's weight layout flattened).
    fn taps(&self) -> usize {
        self.c_in * self.kernel * self.kernel
    }

    /// Floats of the weight `[C_out, C_in, k, k]`.
    pub fn weight_len(&self) -> usize {
        self.c_out * self.taps()
    }
}

/// `relu(conv(x) + bias)` for a batch of samples `x` (`[B, C_in, H, W]` flattened), returning
/// `[B, C_out, H', W']` flattened. `weight` is `[C_out, C_in, k, k]` flattened.
pub(crate) fn forward_relu(geometry: ConvGeometry, x: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let batch = x.len() / geometry.in_len();
    assert_eq!(x.len(), batch * geometry.in_len(), "conv input is not a whole number of samples");
    assert_eq!(weight.len(), geometry.weight_len(), "conv weight size");
    let (c_out, k, p, pitch) = (geometry.c_out, geometry.taps(), geometry.positions(), geometry.cols_pitch());
    let mut y = vec![0f32; batch * geometry.out_len()];
    y.par_chunks_mut(geometry.out_len()).zip(x.par_chunks(geometry.in_len())).for_each_init(
        || (vec![0f32; k * pitch], vec![0f32; c_out * pitch]),
        |(cols, out), (y_b, x_b)| {
            im2col(geometry, x_b, cols, pitch);
            gemm_into(out, Layout::row_major(c_out, pitch), false, weight, Layout::row_major(c_out, k), cols, Layout::row_major(k, pitch));
            for (channel, (row, out)) in y_b.chunks_mut(p).zip(out.chunks(pitch)).enumerate() {
                let b = bias.map_or(0.0, |b| b[channel]);
                row.iter_mut().zip(out).for_each(|(v, &o)| *v = (o + b).max(0.0));
            }
        },
    );
    y
}

/// The gradients of [`forward_relu`] given its input `x`, its output `y` and the gradient of the
/// loss with respect to `y`: `(dW, db, dx)`, with `dx` only when `input_gradient` (the first conv's
/// pixels need none).
pub(crate) fn backward_relu(
    geometry: ConvGeometry,
    x: &[f32],
    y: &[f32],
    grad_y: &[f32],
    weight: &[f32],
    input_gradient: bool,
) -> (Vec<f32>, Vec<f32>, Option<Vec<f32>>) {
    let batch = x.len() / geometry.in_len();
    assert_eq!(x.len(), batch * geometry.in_len(), "conv input is not a whole number of samples");
    assert_eq!(y.len(), batch * geometry.out_len(), "conv output size");
    assert_eq!(grad_y.len(), y.len(), "conv output gradient size");
    assert_eq!(weight.len(), geometry.weight_len(), "conv weight size");
    let (c_out, k, p, pitch) = (geometry.c_out, geometry.taps(), geometry.positions(), geometry.cols_pitch());
    let (in_len, out_len) = (geometry.in_len(), geometry.out_len());
    let dx_len = input_gradient.then_some(in_len);
    let (d_weight_t, d_bias, dx) = accumulate_over_batch(batch, dx_len, geometry.weight_len(), c_out, |s, dx, sums, [grad, cols]| {
        let out = s * out_len..(s + 1) * out_len;
        relu_gradient(&grad_y[out.clone()], Some(&y[out]), grad);
        sums.add_bias(grad, p);
        // dW += g cols^T: [C_out, P] x [P, K].
        cols.resize(k * pitch, 0.0);
        im2col(geometry, &x[s * in_len..(s + 1) * in_len], cols, pitch);
        add_weight_gradient(&mut sums.weight, grad, cols, c_out, k, p, pitch);
        if let Some(dx) = dx {
            // dcols = W^T g: [K, C_out] x [C_out, P], then scattered back onto the input.
            let dcols = Layout { rows: k, cols: p, row_stride: pitch, col_stride: 1 };
            gemm_into(cols, dcols, false, weight, Layout::row_major(c_out, k).transposed(), grad, Layout::row_major(c_out, p));
            col2im(geometry, cols, dx, pitch);
        }
    });
    (transpose(&d_weight_t, k, c_out), d_bias, dx)
}

/// `dW^T += (g cols^T)^T` for `g` `[rows, P]` and `cols` `[K, P]` (row pitch `pitch`), into the
/// *transposed* weight gradient `[K, rows]`: with the destination column-major in `rows`, `gemm`
/// packs only the small `g`, not the im2col matrix.
fn add_weight_gradient(d_weight_t: &mut [f32], grad: &[f32], cols: &[f32], rows: usize, k: usize, p: usize, pitch: usize) {
    let dst = Layout { rows, cols: k, row_stride: 1, col_stride: rows };
    let cols_t = Layout { rows: p, cols: k, row_stride: 1, col_stride: pitch };
    gemm_into(d_weight_t, dst, true, grad, Layout::row_major(rows, p), cols, cols_t);
}

/// `[rows, cols]` from its transpose `[cols, rows]`, both row-major.
fn transpose(t: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    debug_assert_eq!(t.len(), rows * cols);
    let mut out = vec![0f32; rows * cols];
    for (r, row) in t.chunks(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            out[c * rows + r] = v;
        }
    }
    out
}

/// The transposed convolution `x -> relu?(conv_transpose(x) + bias)`, the adjoint of the conv
/// `geometry`: its input `x` is shaped like that conv's output (`[B, C_out, H', W']`), its output
/// like that conv's input (`[B, C_in, H, W]`), and `weight` is the transposed conv's own
/// `[C_out, C_in, k, k]` (PyTorch's `[in, out, k, k]` for ConvTranspose2d). Rows and columns of
/// the output that no tap reaches (the output padding) hold the bias.
pub(crate) fn transposed_forward(geometry: ConvGeometry, x: &[f32], weight: &[f32], bias: Option<&[f32]>, relu: bool) -> Vec<f32> {
    let batch = x.len() / geometry.out_len();
    assert_eq!(x.len(), batch * geometry.out_len(), "transposed conv input is not a whole number of samples");
    assert_eq!(weight.len(), geometry.weight_len(), "transposed conv weight size");
    let (c_out, k, p) = (geometry.c_out, geometry.taps(), geometry.positions());
    let plane = geometry.in_h * geometry.in_w;
    let mut y = vec![0f32; batch * geometry.in_len()];
    y.par_chunks_mut(geometry.in_len()).zip(x.par_chunks(geometry.out_len())).for_each_init(
        || vec![0f32; k * p],
        |cols, (y_b, x_b)| {
            gemm_into(cols, Layout::row_major(k, p), false, weight, Layout::row_major(c_out, k).transposed(), x_b, Layout::row_major(c_out, p));
            col2im(geometry, cols, y_b, p);
            for (channel, row) in y_b.chunks_mut(plane).enumerate() {
                let b = bias.map_or(0.0, |b| b[channel]);
                if relu {
                    row.iter_mut().for_each(|v| *v = (*v + b).max(0.0));
                } else {
                    row.iter_mut().for_each(|v| *v += b);
                }
            }
        },
    );
    y
}

/// The gradients of [`transposed_forward`] given its input `x`, its output `y` (read only for the
/// ReLU, so `None` without one) and the gradient of the loss with respect to `y`: `(dW, db, dx)`.
pub(crate) fn transposed_backward(
    geometry: ConvGeometry,
    x: &[f32],
    y: Option<&[f32]>,
    grad_y: &[f32],
    weight: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let batch = x.len() / geometry.out_len();
    assert_eq!(x.len(), batch * geometry.out_len(), "transposed conv input is not a whole number of samples");
    assert_eq!(grad_y.len(), batch * geometry.in_len(), "transposed conv output gradient size");
    assert!(y.is_none_or(|y| y.len() == grad_y.len()), "transposed conv output size");
    assert_eq!(weight.len(), geometry.weight_len(), "transposed conv weight size");
    let (c_out, k, p, pitch) = (geometry.c_out, geometry.taps(), geometry.positions(), geometry.cols_pitch());
    let (in_len, out_len) = (geometry.in_len(), geometry.out_len());
    let (d_weight_t, d_bias, dx) = accumulate_over_batch(batch, Some(out_len), geometry.weight_len(), geometry.c_in, |s, dx, sums, [grad, cols]| {
        let sample = s * in_len..(s + 1) * in_len;
        relu_gradient(&grad_y[sample.clone()], y.map(|y| &y[sample]), grad);
        sums.add_bias(grad, geometry.in_h * geometry.in_w);
        cols.resize(k * pitch, 0.0);
        im2col(geometry, grad, cols, pitch);
        let x_s = &x[s * out_len..(s + 1) * out_len];
        // dW += x cols^T: [C_out, P] x [P, K]; dx = W cols: [C_out, K] x [K, P].
        add_weight_gradient(&mut sums.weight, x_s, cols, c_out, k, p, pitch);
        let dx = dx.expect("the input gradient is always wanted");
        let cols_layout = Layout { rows: k, cols: p, row_stride: pitch, col_stride: 1 };
        gemm_into(dx, Layout::row_major(c_out, p), false, weight, Layout::row_major(c_out, k), cols, cols_layout);
    });
    (transpose(&d_weight_t, k, c_out), d_bias, dx.expect("requested above"))
}

/// `grad = grad_y` where the ReLU output `y` is positive and 0 elsewhere (PyTorch's
/// threshold_backward); a plain copy without a ReLU.
fn relu_gradient(grad_y: &[f32], y: Option<&[f32]>, grad: &mut Vec<f32>) {
    grad.clear();
    match y {
        Some(y) => grad.extend(grad_y.iter().zip(y).map(|(&g, &y)| if y > 0.0 { g } else { 0.0 })),
        None => grad.extend_from_slice(grad_y),
    }
}

/// One task's summed parameter gradients.
struct Sums {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Sums {
    /// Adds each channel's total of `grad` (`[channels, plane]`) to the bias gradient.
    fn add_bias(&mut self, grad: &[f32], plane: usize) {
        for (sum, row) in self.bias.iter_mut().zip(grad.chunks(plane)) {
            *sum += row.iter().sum::<f32>();
        }
    }
}

/// Runs `per_sample(s, dx_s, sums, scratch)` for every sample `s` of the batch: in parallel over
/// fixed chunks of [`CHUNK`] samples, sequentially within a chunk, then sums the chunks' weight and
/// bias gradients in chunk order (so the result is the same on any number of threads). `dx_s` is
/// the sample's slice of a zeroed input gradient of `dx_len` floats per sample, when asked for;
/// `scratch` is two buffers the closure may size as it likes, reused across a chunk.
fn accumulate_over_batch<F>(
    batch: usize,
    dx_len: Option<usize>,
    weight_len: usize,
    bias_len: usize,
    per_sample: F,
) -> (Vec<f32>, Vec<f32>, Option<Vec<f32>>)
where
    F: Fn(usize, Option<&mut [f32]>, &mut Sums, [&mut Vec<f32>; 2]) + Sync,
{
    let chunk = |index: usize, mut dx: Option<&mut [f32]>| {
        let mut sums = Sums { weight: vec![0f32; weight_len], bias: vec![0f32; bias_len] };
        let (mut first, mut second) = (Vec::new(), Vec::new());
        for s in index * CHUNK..((index + 1) * CHUNK).min(batch) {
            let dx_s = dx.as_deref_mut().zip(dx_len).map(|(dx, len)| &mut dx[(s - index * CHUNK) * len..][..len]);
            per_sample(s, dx_s, &mut sums, [&mut first, &mut second]);
        }
        sums
    };
    let mut dx = dx_len.map(|len| vec![0f32; batch * len]);
    let partials: Vec<Sums> = match (dx.as_mut(), dx_len) {
        (Some(dx), Some(len)) => dx.par_chunks_mut(CHUNK * len).enumerate().map(|(index, dx)| chunk(index, Some(dx))).collect(),
        _ => (0..batch.div_ceil(CHUNK)).into_par_iter().map(|index| chunk(index, None)).collect(),
    };
    let mut total = Sums { weight: vec![0f32; weight_len], bias: vec![0f32; bias_len] };
    for part in partials {
        total.weight.iter_mut().zip(part.weight).for_each(|(sum, v)| *sum += v);
        total.bias.iter_mut().zip(part.bias).for_each(|(sum, v)| *sum += v);
    }
    (total.weight, total.bias, dx)
}

/// `cols[(c, i, j), (y, x)] = x[c, s*y + i, s*x + j]`: `[C_in*k*k, H'*W']` with rows `pitch` floats
/// apart, each row the input channel shifted by one tap.
fn im2col(geometry: ConvGeometry, x: &[f32], cols: &mut [f32], pitch: usize) {
    let ConvGeometry { c_in, in_h, in_w, kernel, stride, .. } = geometry;
    let (out_h, out_w, p) = (geometry.out_h(), geometry.out_w(), geometry.positions());
    for c in 0..c_in {
        let channel = &x[c * in_h * in_w..(c + 1) * in_h * in_w];
        for i in 0..kernel {
            for j in 0..kernel {
                let row = &mut cols[((c * kernel + i) * kernel + j) * pitch..][..p];
                for (y, dst) in row.chunks_exact_mut(out_w).enumerate().take(out_h) {
                    let src = &channel[(stride * y + i) * in_w + j..];
                    if stride == 1 {
                        dst.copy_from_slice(&src[..out_w]);
                    } else {
                        dst.iter_mut().zip(src.iter().step_by(stride)).for_each(|(d, &v)| *d = v);
                    }
                }
            }
        }
    }
}

/// The adjoint of [`im2col`]: `dx[c, s*y + i, s*x + j] += cols[(c, i, j), (y, x)]` over all taps,
/// into a zeroed `dx`.
fn col2im(geometry: ConvGeometry, cols: &[f32], dx: &mut [f32], pitch: usize) {
    let ConvGeometry { c_in, in_h, in_w, kernel, stride, .. } = geometry;
    let (out_w, p) = (geometry.out_w(), geometry.positions());
    for c in 0..c_in {
        let channel = &mut dx[c * in_h * in_w..(c + 1) * in_h * in_w];
        for i in 0..kernel {
            for j in 0..kernel {
                let row = &cols[((c * kernel + i) * kernel + j) * pitch..][..p];
                for (y, src) in row.chunks_exact(out_w).enumerate() {
                    let dst = &mut channel[(stride * y + i) * in_w + j..];
                    if stride == 1 {
                        dst[..out_w].iter_mut().zip(src).for_each(|(d, &v)| *d += v);
                    } else {
                        dst.iter_mut().step_by(stride).zip(src).for_each(|(d, &v)| *d += v);
                    }
                }
            }
        }
    }
}

/// A strided matrix: element `(r, c)` at `r * row_stride + c * col_stride`.
#[derive(Clone, Copy, Debug)]
struct Layout {
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl Layout {
    fn row_major(rows: usize, cols: usize) -> Layout {
        Layout { rows, cols, row_stride: cols, col_stride: 1 }
    }

    fn transposed(self) -> Layout {
        Layout { rows: self.cols, cols: self.rows, row_stride: self.col_stride, col_stride: self.row_stride }
    }

    /// Floats from the first element to one past the last.
    fn span(&self) -> usize {
        if self.rows == 0 || self.cols == 0 { 0 } else { (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride + 1 }
    }
}

/// `dst = lhs rhs` (or `dst += lhs rhs` when `accumulate`), single-threaded: callers parallelise
/// over samples, which keeps the result independent of the thread count.
fn gemm_into(dst: &mut [f32], d: Layout, accumulate: bool, lhs: &[f32], l: Layout, rhs: &[f32], r: Layout) {
    assert!(d.rows == l.rows && d.cols == r.cols && l.cols == r.rows, "gemm shapes {d:?} = {l:?} x {r:?}");
    assert!(d.span() <= dst.len() && l.span() <= lhs.len() && r.span() <= rhs.len(), "gemm operand out of bounds");
    let stride = |s: usize| isize::try_from(s).expect("stride fits isize");
    // SAFETY: every element the three layouts address lies inside its slice (checked above), and
    // `dst` is borrowed mutably, so it overlaps neither operand.
    unsafe {
        gemm::gemm(
            d.rows,
            d.cols,
            l.cols,
            dst.as_mut_ptr(),
            stride(d.col_stride),
            stride(d.row_stride),
            accumulate,
            lhs.as_ptr(),
            stride(l.col_stride),
            stride(l.row_stride),
            rhs.as_ptr(),
            stride(r.col_stride),
            stride(r.row_stride),
            1.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one output at a time, in f64.
    fn naive(geometry: ConvGeometry, x: &[f32], weight: &[f32], bias: &[f32]) -> Vec<f64> {
        let ConvGeometry { c_in, c_out, in_h, in_w, kernel, stride } = geometry;
        let (out_h, out_w) = (geometry.out_h(), geometry.out_w());
        let batch = x.len() / geometry.in_len();
        let mut y = vec![0f64; batch * geometry.out_len()];
        for b in 0..batch {
            for o in 0..c_out {
                for oy in 0..out_h {
                    for ox in 0..out_w {
                        let mut sum = f64::from(bias[o]);
                        for c in 0..c_in {
                            for i in 0..kernel {
                                for j in 0..kernel {
                                    let xv = x[((b * c_in + c) * in_h + stride * oy + i) * in_w + stride * ox + j];
                                    sum += f64::from(xv) * f64::from(weight[((o * c_in + c) * kernel + i) * kernel + j]);
                                }
                            }
                        }
                        y[((b * c_out + o) * out_h + oy) * out_w + ox] = sum.max(0.0);
                    }
                }
            }
        }
        y
    }

    /// The transposed conv by its definition (each input element scatters its taps), in f64.
    fn naive_transposed(geometry: ConvGeometry, x: &[f32], weight: &[f32], bias: &[f32], relu: bool) -> Vec<f64> {
        let ConvGeometry { c_in, c_out, in_h, in_w, kernel, stride } = geometry;
        let (out_h, out_w) = (geometry.out_h(), geometry.out_w());
        let batch = x.len() / geometry.out_len();
        let mut y = vec![0f64; batch * geometry.in_len()];
        for b in 0..batch {
            for c in 0..c_in {
                for v in &mut y[(b * c_in + c) * in_h * in_w..][..in_h * in_w] {
                    *v = f64::from(bias[c]);
                }
            }
            for o in 0..c_out {
                for oy in 0..out_h {
                    for ox in 0..out_w {
                        let xv = f64::from(x[((b * c_out + o) * out_h + oy) * out_w + ox]);
                        for c in 0..c_in {
                            for i in 0..kernel {
                                for j in 0..kernel {
                                    let w = f64::from(weight[((o * c_in + c) * kernel + i) * kernel + j]);
                                    y[((b * c_in + c) * in_h + stride * oy + i) * in_w + stride * ox + j] += xv * w;
                                }
                            }
                        }
                    }
                }
            }
        }
        if relu {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        y
    }

    fn values(n: usize, salt: usize) -> Vec<f32> {
        (0..n).map(|i| (((i + salt) * 2654435761usize) >> 20 & 0xff) as f32 / 128.0 - 1.0).collect()
    }

    /// Asserts that `analytic[i]` is the central finite difference of `loss` in `params[i]`, for
    /// every `every`-th parameter. The losses are piecewise linear (ReLU), so the step is small
    /// enough that no output crosses a kink.
    fn check_gradient(name: &str, analytic: &[f32], params: &[f32], every: usize, loss: impl Fn(&[f32]) -> f64) {
        let h = 1e-4f32;
        for index in (0..params.len()).step_by(every) {
            let (mut plus, mut minus) = (params.to_vec(), params.to_vec());
            plus[index] += h;
            minus[index] -= h;
            let numeric = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(h));
            let got = f64::from(analytic[index]);
            assert!((got - numeric).abs() < 1e-2 * numeric.abs().max(1.0), "{name}[{index}]: {got} vs numeric {numeric}");
        }
    }

    fn weighted(y: Vec<f64>, w: &[f32]) -> f64 {
        y.iter().zip(w).map(|(a, b)| a * f64::from(*b)).sum()
    }

    /// Forward equals the definition; the backward equals central finite differences of
    /// `sum(w_out * y)` in the weights, the bias and the input, for both strides and a batch that
    /// is not a multiple of the chunk.
    #[test]
    fn conv_matches_the_definition() {
        for stride in [1, 2] {
            let geometry = ConvGeometry { c_in: 3, c_out: 4, in_h: 9, in_w: 8, kernel: 3, stride };
            let batch = CHUNK + 3;
            let x = values(batch * geometry.in_len(), 1);
            let weight = values(geometry.weight_len(), 2);
            let bias = values(geometry.c_out, 3);
            let y = forward_relu(geometry, &x, &weight, Some(&bias));
            for (a, b) in y.iter().zip(naive(geometry, &x, &weight, &bias)) {
                assert!((f64::from(*a) - b).abs() < 1e-4, "forward {a} vs definition {b}");
            }
            let w_out = values(y.len(), 4);
            let (d_weight, d_bias, dx) = backward_relu(geometry, &x, &y, &w_out, &weight, true);
            check_gradient("dW", &d_weight, &weight, 7, |w| weighted(naive(geometry, &x, w, &bias), &w_out));
            check_gradient("db", &d_bias, &bias, 1, |b| weighted(naive(geometry, &x, &weight, b), &w_out));
            check_gradient("dx", &dx.unwrap(), &x, 13, |x| weighted(naive(geometry, x, &weight, &bias), &w_out));
            let (_, _, none) = backward_relu(geometry, &x, &y, &w_out, &weight, false);
            assert!(none.is_none());
        }
    }

    /// The same for the transposed conv, with and without its ReLU, including a stride-2 output
    /// with a row and a column no tap reaches (ConvTranspose2d's output padding).
    #[test]
    fn transposed_conv_matches_the_definition() {
        for (stride, relu) in [(1, true), (2, false), (2, true)] {
            let geometry = ConvGeometry { c_in: 2, c_out: 3, in_h: 10, in_w: 8, kernel: 3, stride };
            let batch = CHUNK + 1;
            let x = values(batch * geometry.out_len(), 5);
            let weight = values(geometry.weight_len(), 6);
            let bias = values(geometry.c_in, 7);
            let y = transposed_forward(geometry, &x, &weight, Some(&bias), relu);
            for (a, b) in y.iter().zip(naive_transposed(geometry, &x, &weight, &bias, relu)) {
                assert!((f64::from(*a) - b).abs() < 1e-4, "transposed forward {a} vs definition {b}");
            }
            let w_out = values(y.len(), 8);
            let (d_weight, d_bias, dx) = transposed_backward(geometry, &x, relu.then_some(&y[..]), &w_out, &weight);
            let loss = |x: &[f32], w: &[f32], b: &[f32]| weighted(naive_transposed(geometry, x, w, b, relu), &w_out);
            check_gradient("dW", &d_weight, &weight, 5, |w| loss(&x, w, &bias));
            check_gradient("db", &d_bias, &bias, 1, |b| loss(&x, &weight, b));
            check_gradient("dx", &dx, &x, 3, |x| loss(x, &weight, &bias));
        }
    }
}
