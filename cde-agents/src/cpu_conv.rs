//! The encoder's convolutions on the CPU, forward and backward, as plain slice code: im2col and one
//! GEMM per sample (the `gemm` crate burn-flex itself uses, with its AVX-512 kernels switched on),
//! parallel over the batch with rayon. The encoder's convs run channels-last (`[B, H, W, C]`, see
//! [`forward_relu`]); the decoder's transposed convs channel-major (`[B, C, H, W]`).
//!
//! # Why
//! The encoder is most of a DrQ-v2 update (4 convs over 9x84x84 frames, 21.6 GFLOP per forward
//! at batch 256, done for `obs` and `next_obs`, plus the backward). burn-flex's generic conv
//! runs the im2col over the whole batch at once, builds its conv gradients as further convs or
//! transposed convs with a scalar col2im, and allocates a fresh 55 MB tensor for every step in
//! between. Written for exactly this case (valid padding, square kernel, no dilation, no groups,
//! bias, ReLU fused) the forward is one `[H'W', k*k*C_in] x [k*k*C_in, C_out]` product per sample
//! whose im2col matrix (1.5 MB) stays in cache, and the backward per sample is the weight
//! gradient `cols^T g`, the column gradient `g W` and a col2im.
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

/// `relu(conv(x) + bias)` for a batch of channels-last samples `x` (`[B, H, W, C_in]` flattened),
/// returning `[B, H', W', C_out]` flattened. `weight` is PyTorch's `[C_out, C_in, k, k]` flattened.
///
/// Channels-last keeps the GEMM's inner dimension contiguous on both sides: the im2col matrix is
/// `[H'W', k·k·C_in]` (each position's taps in one row, `k` runs of `k·C_in` floats copied from the
/// input), and the product `[H'W', K] x [K, C_out]` writes the output in place. Laid out channel-
/// major instead (`[K, H'W']`), the `gemm` crate has to repack the im2col matrix for every sample
/// and reaches about 60 % of the rate (measured on AVX2: 43-54 against 73-91 GFLOP per CPU-s).
pub(crate) fn forward_relu(geometry: ConvGeometry, x: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let batch = x.len() / geometry.in_len();
    assert_eq!(x.len(), batch * geometry.in_len(), "conv input is not a whole number of samples");
    assert_eq!(weight.len(), geometry.weight_len(), "conv weight size");
    let (c_out, k, p) = (geometry.c_out, geometry.taps(), geometry.positions());
    let weight = taps_last(weight, geometry);
    let mut y = vec![0f32; batch * geometry.out_len()];
    y.par_chunks_mut(geometry.out_len()).zip(x.par_chunks(geometry.in_len())).for_each(|(y_b, x_b)| {
        with_scratch(|[cols, _]| {
            // Every element is written by the im2col: no zeroing needed.
            cols.resize(p * k, 0.0);
            im2col_hwc(geometry, x_b, cols);
            // y[p, o] = sum_t cols[p, t] W[o, t]: [C_out, K] x [K, P] into a column-major [C_out, P].
            let out = Layout { rows: c_out, cols: p, row_stride: 1, col_stride: c_out };
            let cols_t = Layout { rows: k, cols: p, row_stride: 1, col_stride: k };
            gemm_into(y_b, out, false, &weight, Layout::row_major(c_out, k), cols, cols_t);
            for position in y_b.chunks_exact_mut(c_out) {
                match bias {
                    Some(bias) => position.iter_mut().zip(bias).for_each(|(v, &b)| *v = (*v + b).max(0.0)),
                    None => position.iter_mut().for_each(|v| *v = v.max(0.0)),
                }
            }
        });
    });
    y
}

thread_local! {
    /// Two scratch buffers per thread, kept between calls: a batch-64 update would otherwise
    /// allocate and zero about 30 MB of im2col matrices per layer.
    static SCRATCH: std::cell::RefCell<[Vec<f32>; 2]> = const { std::cell::RefCell::new([Vec::new(), Vec::new()]) };
}

/// Runs `f` with this thread's two scratch buffers (fresh ones should the thread's be in use).
/// Their contents are whatever the last user left: `f` sizes and overwrites them.
fn with_scratch<R>(f: impl FnOnce([&mut Vec<f32>; 2]) -> R) -> R {
    SCRATCH.with(|scratch| match scratch.try_borrow_mut() {
        Ok(mut buffers) => {
            let [first, second] = &mut *buffers;
            f([first, second])
        }
        Err(_) => f([&mut Vec::new(), &mut Vec::new()]),
    })
}

/// The gradients of [`forward_relu`] given its (channels-last) input `x`, its output `y` and the
/// gradient of the loss with respect to `y`: `(dW, db, dx)`, `dW` in PyTorch's `[C_out, C_in, k,
/// k]` and `dx` channels-last, only when `input_gradient` (the first conv's pixels need none).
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
    let (c_out, k, p) = (geometry.c_out, geometry.taps(), geometry.positions());
    let (in_len, out_len) = (geometry.in_len(), geometry.out_len());
    let weight = taps_last(weight, geometry);
    let dx_len = input_gradient.then_some(in_len);
    let (d_weight_t, d_bias, dx) = accumulate_over_batch(batch, dx_len, geometry.weight_len(), c_out, |s, dx, sums, [grad, cols]| {
        let out = s * out_len..(s + 1) * out_len;
        relu_gradient(&grad_y[out.clone()], Some(&y[out]), grad);
        // Each channel's total over the positions, summed in position order, then added.
        let mut bias = vec![0f32; c_out];
        for position in grad.chunks_exact(c_out) {
            bias.iter_mut().zip(position).for_each(|(sum, &g)| *sum += g);
        }
        sums.bias.iter_mut().zip(bias).for_each(|(sum, b)| *sum += b);
        // dW^T += cols^T g: [K, P] x [P, C_out], into the row-major [K, C_out].
        cols.resize(p * k, 0.0);
        im2col_hwc(geometry, &x[s * in_len..(s + 1) * in_len], cols);
        let cols_t = Layout { rows: k, cols: p, row_stride: 1, col_stride: k };
        gemm_into(&mut sums.weight, Layout::row_major(k, c_out), true, cols, cols_t, grad, Layout::row_major(p, c_out));
        if let Some(dx) = dx {
            // dcols = g W: [P, C_out] x [C_out, K], then scattered back onto the input.
            gemm_into(cols, Layout::row_major(p, k), false, grad, Layout::row_major(p, c_out), &weight, Layout::row_major(c_out, k));
            col2im_hwc(geometry, cols, dx);
        }
    });
    (taps_first(&d_weight_t, geometry), d_bias, dx)
}

/// PyTorch's `[C_out, C_in, k, k]` weight as `[C_out, k, k, C_in]`, the tap order of
/// [`im2col_hwc`].
fn taps_last(weight: &[f32], geometry: ConvGeometry) -> Vec<f32> {
    let ConvGeometry { c_in, c_out, kernel, .. } = geometry;
    let mut out = vec![0f32; weight.len()];
    for o in 0..c_out {
        for c in 0..c_in {
            for t in 0..kernel * kernel {
                out[(o * kernel * kernel + t) * c_in + c] = weight[(o * c_in + c) * kernel * kernel + t];
            }
        }
    }
    out
}

/// The transposed weight gradient `[k, k, C_in, C_out]` of [`backward_relu`] as PyTorch's
/// `[C_out, C_in, k, k]`.
fn taps_first(d_weight_t: &[f32], geometry: ConvGeometry) -> Vec<f32> {
    let ConvGeometry { c_in, c_out, kernel, .. } = geometry;
    let mut out = vec![0f32; d_weight_t.len()];
    for t in 0..kernel * kernel {
        for c in 0..c_in {
            for o in 0..c_out {
                out[(o * c_in + c) * kernel * kernel + t] = d_weight_t[(t * c_in + c) * c_out + o];
            }
        }
    }
    out
}

/// `[B, C, H, W]` samples as `[B, H, W, C]` (channels-last), or back with `to_channels_last`
/// false.
pub(crate) fn transpose_channels(x: &[f32], channels: usize, plane: usize, to_channels_last: bool) -> Vec<f32> {
    let sample = channels * plane;
    assert_eq!(x.len() % sample.max(1), 0, "not a whole number of samples");
    let mut out = vec![0f32; x.len()];
    out.par_chunks_mut(sample).zip(x.par_chunks(sample)).for_each(|(out, x)| {
        for c in 0..channels {
            for position in 0..plane {
                if to_channels_last {
                    out[position * channels + c] = x[c * plane + position];
                } else {
                    out[c * plane + position] = x[position * channels + c];
                }
            }
        }
    });
    out
}

/// The channels-last im2col: `cols[(y, x), (i, j, c)] = x[s*y + i, s*x + j, c]`, `[H'W', k·k·C_in]`
/// row-major; for each position and kernel row the `k·C_in` taps are one contiguous run of the
/// input.
fn im2col_hwc(geometry: ConvGeometry, x: &[f32], cols: &mut [f32]) {
    let ConvGeometry { c_in, in_w, kernel, stride, .. } = geometry;
    let (out_h, out_w, run) = (geometry.out_h(), geometry.out_w(), kernel * c_in);
    let mut rows = cols.chunks_exact_mut(geometry.taps());
    for y in 0..out_h {
        for x_out in 0..out_w {
            let row = rows.next().expect("one im2col row per position");
            for (i, dst) in row.chunks_exact_mut(run).enumerate() {
                let start = ((stride * y + i) * in_w + stride * x_out) * c_in;
                dst.copy_from_slice(&x[start..start + run]);
            }
        }
    }
}

/// The adjoint of [`im2col_hwc`]: `dx[s*y + i, s*x + j, c] += cols[(y, x), (i, j, c)]`, into a
/// zeroed channels-last `dx`.
fn col2im_hwc(geometry: ConvGeometry, cols: &[f32], dx: &mut [f32]) {
    let ConvGeometry { c_in, in_w, kernel, stride, .. } = geometry;
    let (out_h, out_w, run) = (geometry.out_h(), geometry.out_w(), kernel * c_in);
    let mut rows = cols.chunks_exact(geometry.taps());
    for y in 0..out_h {
        for x_out in 0..out_w {
            let row = rows.next().expect("one im2col row per position");
            for (i, src) in row.chunks_exact(run).enumerate() {
                let start = ((stride * y + i) * in_w + stride * x_out) * c_in;
                dx[start..start + run].iter_mut().zip(src).for_each(|(d, &v)| *d += v);
            }
        }
    }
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
        // The scratch holds its last user's values: the padding columns must be 0 again.
        cols.chunks_exact_mut(pitch).for_each(|row| row[p..].fill(0.0));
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
/// `scratch` is two buffers the closure may size as it likes (and must overwrite: they hold
/// whatever their last user left), reused across chunks on each thread.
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
        with_scratch(|[first, second]| {
            for s in index * CHUNK..((index + 1) * CHUNK).min(batch) {
                let dx_s = dx.as_deref_mut().zip(dx_len).map(|(dx, len)| &mut dx[(s - index * CHUNK) * len..][..len]);
                per_sample(s, dx_s, &mut sums, [&mut *first, &mut *second]);
            }
        });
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
            // The kernels run channels-last; the definition and the checks are channel-major.
            let (in_plane, out_plane) = (geometry.in_h * geometry.in_w, geometry.out_h() * geometry.out_w());
            let x_last = transpose_channels(&x, geometry.c_in, in_plane, true);
            let y_last = forward_relu(geometry, &x_last, &weight, Some(&bias));
            let y = transpose_channels(&y_last, geometry.c_out, out_plane, false);
            for (a, b) in y.iter().zip(naive(geometry, &x, &weight, &bias)) {
                assert!((f64::from(*a) - b).abs() < 1e-4, "forward {a} vs definition {b}");
            }
            let w_out = values(y.len(), 4);
            let w_out_last = transpose_channels(&w_out, geometry.c_out, out_plane, true);
            let (d_weight, d_bias, dx) = backward_relu(geometry, &x_last, &y_last, &w_out_last, &weight, true);
            let dx = transpose_channels(&dx.unwrap(), geometry.c_in, in_plane, false);
            check_gradient("dW", &d_weight, &weight, 7, |w| weighted(naive(geometry, &x, w, &bias), &w_out));
            check_gradient("db", &d_bias, &bias, 1, |b| weighted(naive(geometry, &x, &weight, b), &w_out));
            check_gradient("dx", &dx, &x, 13, |x| weighted(naive(geometry, x, &weight, &bias), &w_out));
            let (_, _, none) = backward_relu(geometry, &x_last, &y_last, &w_out_last, &weight, false);
            assert!(none.is_none());
            assert_eq!(transpose_channels(&x_last, geometry.c_in, in_plane, false), x, "the transposes are inverses");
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
