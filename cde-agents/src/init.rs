//! DrQ-v2's `weight_init` (drqv2 `utils.py`): orthogonal weights (gain 1 for Linear, sqrt(2) for Conv2d
//! and ConvTranspose2d), zero biases, LayerNorm at (1, 0, eps 1e-5).
//!
//! The weights are drawn on the CPU from the agent's seeded ChaCha stream and orthogonalised here
//! (Householder QR in f64, signs fixed by diag(R) as `torch.nn.init.orthogonal_` does), then
//! uploaded. So a seed gives bit-identical initial networks on every device, which is what lets
//! the wgpu test compare its losses with flex's.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::{Device, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `torch.nn.init.calculate_gain('relu')`.
pub(crate) const RELU_GAIN: f64 = std::f64::consts::SQRT_2;

/// A `rows x cols` (semi-)orthogonal matrix, row-major, scaled by `gain`: orthonormal rows when
/// `rows <= cols`, orthonormal columns otherwise. Same recipe as `torch.nn.init.orthogonal_`: a
/// standard normal matrix (transposed when wide), its QR, Q times sign(diag(R)).
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut impl Rng) -> Vec<f32> {
    assert!(rows > 0 && cols > 0, "orthogonal init needs a non-empty matrix");
    let flat: Vec<f64> = (0..rows * cols).map(|_| rng.sample::<f64, _>(StandardNormal)).collect();
    // Work on a tall m x n matrix (m >= n), stored column-major so reflectors touch contiguous
    // memory.
    let (m, n, transposed) = if rows < cols { (cols, rows, true) } else { (rows, cols, false) };
    let mut a = vec![0.0f64; m * n];
    for r in 0..rows {
        for c in 0..cols {
            let (i, j) = if transposed { (c, r) } else { (r, c) };
            a[j * m + i] = flat[r * cols + c];
        }
    }
    let q = householder_q(&mut a, m, n);
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let (i, j) = if transposed { (c, r) } else { (r, c) };
            out[r * cols + c] = (q[j * m + i] * gain) as f32;
        }
    }
    out
}

/// Thin Q (m x n, column-major) of the column-major m x n matrix `a` (m >= n), with the columns'
/// signs chosen so that diag(R) > 0. `a` is overwritten by the reflectors.
fn householder_q(a: &mut [f64], m: usize, n: usize) -> Vec<f64> {
    let mut reflectors: Vec<Vec<f64>> = Vec::with_capacity(n);
    let mut diag_sign = vec![1.0f64; n];
    for k in 0..n {
        let column = &a[k * m + k..(k + 1) * m];
        let norm = column.iter().map(|x| x * x).sum::<f64>().sqrt();
        let x0 = column[0];
        // R[k][k] = -sign(x0) * norm with this reflector.
        let alpha = if x0 >= 0.0 { -norm } else { norm };
        diag_sign[k] = if alpha >= 0.0 { 1.0 } else { -1.0 };
        let mut v: Vec<f64> = column.to_vec();
        v[0] -= alpha;
        let v_norm_sq = v.iter().map(|x| x * x).sum::<f64>();
        if v_norm_sq > 0.0 {
            let scale = 1.0 / v_norm_sq.sqrt();
            v.iter_mut().for_each(|x| *x *= scale);
            for j in k + 1..n {
                let col = &mut a[j * m + k..(j + 1) * m];
                let dot = 2.0 * col.iter().zip(&v).map(|(c, v)| c * v).sum::<f64>();
                col.iter_mut().zip(&v).for_each(|(c, v)| *c -= dot * v);
            }
        } else {
            v.iter_mut().for_each(|x| *x = 0.0);
        }
        reflectors.push(v);
    }
    // Q = H_0 H_1 ... H_{n-1} applied to the first n columns of the identity.
    let mut q = vec![0.0f64; m * n];
    for j in 0..n {
        q[j * m + j] = 1.0;
    }
    for (k, v) in reflectors.iter().enumerate().rev() {
        for j in 0..n {
            let col = &mut q[j * m + k..(j + 1) * m];
            let dot = 2.0 * col.iter().zip(v).map(|(c, v)| c * v).sum::<f64>();
            if dot != 0.0 {
                col.iter_mut().zip(v).for_each(|(c, v)| *c -= dot * v);
            }
        }
    }
    for (j, sign) in diag_sign.iter().enumerate() {
        if *sign < 0.0 {
            q[j * m..(j + 1) * m].iter_mut().for_each(|x| *x = -*x);
        }
    }
    q
}

/// Builds layers with DrQ-v2's init from one seeded stream, on one device.
pub(crate) struct LayerInit<'a> {
    pub(crate) rng: &'a mut ChaCha8Rng,
    pub(crate) device: &'a Device,
}

impl LayerInit<'_> {
    /// Linear(d_in -> d_out): orthogonal weight with `gain` (PyTorch's [out, in] matrix, stored
    /// transposed as Burn's [in, out]), zero bias.
    pub(crate) fn linear(&mut self, d_in: usize, d_out: usize, gain: f64) -> Linear {
        let torch_layout = orthogonal(d_out, d_in, gain, self.rng);
        let mut burn_layout = vec![0.0f32; d_in * d_out];
        for o in 0..d_out {
            for i in 0..d_in {
                burn_layout[i * d_out + o] = torch_layout[o * d_in + i];
            }
        }
        let mut layer =
            LinearConfig::new(d_in, d_out).with_initializer(Initializer::Zeros).init(self.device);
        layer.weight = Param::from_data(TensorData::new(burn_layout, [d_in, d_out]), self.device);
        layer
    }

    /// Conv2d(c_in -> c_out, k x k, stride), no padding, orthogonal weight with `gain`, zero bias.
    pub(crate) fn conv2d(&mut self, c_in: usize, c_out: usize, kernel: usize, stride: usize, gain: f64) -> Conv2d {
        let weight = orthogonal(c_out, c_in * kernel * kernel, gain, self.rng);
        let mut layer = Conv2dConfig::new([c_in, c_out], [kernel, kernel])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Valid)
            .with_initializer(Initializer::Zeros)
            .init(self.device);
        layer.weight =
            Param::from_data(TensorData::new(weight, [c_out, c_in, kernel, kernel]), self.device);
        layer
    }

    /// ConvTranspose2d(c_in -> c_out, k x k, stride, output padding), orthogonal weight with
    /// `gain` over PyTorch's [c_in, c_out * k * k] view, zero bias.
    pub(crate) fn conv_transpose2d(
        &mut self,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        padding_out: usize,
        gain: f64,
    ) -> ConvTranspose2d {
        let weight = orthogonal(c_in, c_out * kernel * kernel, gain, self.rng);
        let mut layer = ConvTranspose2dConfig::new([c_in, c_out], [kernel, kernel])
            .with_stride([stride, stride])
            .with_padding_out([padding_out, padding_out])
            .with_initializer(Initializer::Zeros)
            .init(self.device);
        layer.weight =
            Param::from_data(TensorData::new(weight, [c_in, c_out, kernel, kernel]), self.device);
        layer
    }

    /// LayerNorm(d) with PyTorch's defaults: gamma 1, beta 0, eps 1e-5.
    pub(crate) fn layer_norm(&mut self, d: usize) -> LayerNorm {
        LayerNormConfig::new(d).with_epsilon(1e-5).init(self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn gram(matrix: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let n = if by_rows { rows } else { cols };
        let at = |r: usize, c: usize| f64::from(matrix[r * cols + c]);
        let mut g = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..n {
                g[a * n + b] = if by_rows {
                    (0..cols).map(|c| at(a, c) * at(b, c)).sum()
                } else {
                    (0..rows).map(|r| at(r, a) * at(r, b)).sum()
                };
            }
        }
        g
    }

    fn assert_scaled_identity(g: &[f64], n: usize, scale: f64) {
        for a in 0..n {
            for b in 0..n {
                let expected = if a == b { scale } else { 0.0 };
                assert!((g[a * n + b] - expected).abs() < 1e-4, "G[{a},{b}] = {}", g[a * n + b]);
            }
        }
    }

    #[test]
    fn wide_matrices_get_orthonormal_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let w = orthogonal(6, 20, 1.0, &mut rng);
        assert_scaled_identity(&gram(&w, 6, 20, true), 6, 1.0);
    }

    #[test]
    fn tall_matrices_get_orthonormal_columns_with_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let w = orthogonal(30, 7, RELU_GAIN, &mut rng);
        assert_scaled_identity(&gram(&w, 30, 7, false), 7, 2.0);
    }

    #[test]
    fn square_matrices_are_orthogonal_and_seeded() {
        let w1 = orthogonal(16, 16, 1.0, &mut ChaCha8Rng::seed_from_u64(5));
        let w2 = orthogonal(16, 16, 1.0, &mut ChaCha8Rng::seed_from_u64(5));
        let w3 = orthogonal(16, 16, 1.0, &mut ChaCha8Rng::seed_from_u64(6));
        assert_eq!(w1, w2);
        assert_ne!(w1, w3);
        assert_scaled_identity(&gram(&w1, 16, 16, true), 16, 1.0);
        assert_scaled_identity(&gram(&w1, 16, 16, false), 16, 1.0);
    }

    #[test]
    fn layers_carry_the_orthogonal_weights_and_zero_biases() {
        let device = Device::flex();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut init = LayerInit { rng: &mut rng, device: &device };
        let linear = init.linear(40, 5, 1.0);
        let conv = init.conv2d(3, 4, 3, 2, RELU_GAIN);
        // Burn stores Linear as [in, out]: its columns are PyTorch's orthonormal rows.
        let w: Vec<f32> = linear.weight.val().into_data().try_to_vec().unwrap();
        assert_scaled_identity(&gram(&w, 40, 5, false), 5, 1.0);
        let b: Vec<f32> = linear.bias.as_ref().unwrap().val().into_data().try_to_vec().unwrap();
        assert!(b.iter().all(|x| *x == 0.0));
        // Conv weights: [c_out, c_in * k * k] has orthonormal rows, times gain^2 = 2.
        let w: Vec<f32> = conv.weight.val().into_data().try_to_vec().unwrap();
        assert_scaled_identity(&gram(&w, 4, 27, true), 4, 2.0);
    }
}
