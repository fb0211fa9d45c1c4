//! Adam exactly as `torch.optim.Adam` computes it (no weight decay, no AMSGrad), with its state
//! keyed by parameter path so that it survives a checkpoint round trip bit for bit.
//!
//! Burn's own `ModuleOptimizer` keys its state by `ParamId`, which is fresh on every
//! construction, and restores records on `Device::default()`; neither fits a checkpoint that is
//! rebuilt from a config and may move between flex and wgpu. The arithmetic here is PyTorch's:
//!
//! ```text
//! m = b1 m + (1 - b1) g          v = b2 v + (1 - b2) g^2          t += 1
//! p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::params::HostTensor;

/// Hyperparameters of [`Adam`]; PyTorch's defaults except the learning rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment (0.9).
    pub beta1: f64,
    /// Decay of the second moment (0.999).
    pub beta2: f64,
    /// Added to the denominator (PyTorch 1e-8).
    pub eps: f64,
}

impl AdamConfig {
    /// PyTorch's defaults with learning rate `lr` and epsilon `eps`.
    pub fn new(lr: f64, eps: f64) -> AdamConfig {
        AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps }
    }
}

#[derive(Clone, Debug)]
struct Moments {
    step: u64,
    /// First moment, flattened.
    m: Tensor<1>,
    /// Second moment, flattened.
    v: Tensor<1>,
}

/// One Adam optimizer; it may drive several modules, each under its own prefix.
#[derive(Clone, Debug)]
pub struct Adam {
    config: AdamConfig,
    moments: BTreeMap<String, Moments>,
}

impl Adam {
    /// A fresh optimizer with zero moments.
    pub fn new(config: AdamConfig) -> Adam {
        Adam { config, moments: BTreeMap::new() }
    }

    /// Its hyperparameters.
    pub fn config(&self) -> AdamConfig {
        self.config
    }

    /// Applies one step to every parameter of `module` that has a gradient in `grads` (removing
    /// it), and returns the updated module. Parameters without a gradient are left as they are.
    pub fn step<M: Module>(&mut self, prefix: &str, module: M, grads: &mut GradientsParams) -> M {
        let mut mapper = StepMapper {
            prefix,
            path: Vec::new(),
            config: self.config,
            moments: &mut self.moments,
            grads,
        };
        module.map(&mut mapper)
    }

    /// The state as host tensors (`<path>.m`, `<path>.v`) and step counts (`<path>`).
    pub(crate) fn export(&self) -> (BTreeMap<String, HostTensor>, BTreeMap<String, u64>) {
        let mut tensors = BTreeMap::new();
        let mut steps = BTreeMap::new();
        for (path, moments) in &self.moments {
            tensors.insert(format!("{path}.m"), HostTensor::from_tensor(moments.m.clone()));
            tensors.insert(format!("{path}.v"), HostTensor::from_tensor(moments.v.clone()));
            steps.insert(path.clone(), moments.step);
        }
        (tensors, steps)
    }

    /// Restores the state written by [`Adam::export`]; `device` is where the moments live (the
    /// parameters' device without autodiff).
    pub(crate) fn import(
        &mut self,
        tensors: &mut BTreeMap<String, HostTensor>,
        steps: &BTreeMap<String, u64>,
        device: &burn::tensor::Device,
    ) -> std::result::Result<(), String> {
        self.moments.clear();
        for (path, step) in steps {
            let mut take = |suffix: &str| {
                let key = format!("{path}.{suffix}");
                let tensor = tensors.remove(&key).ok_or_else(|| format!("has no optimizer tensor `{key}`"))?;
                if tensor.dims.len() != 1 {
                    return Err(format!("optimizer tensor `{key}` has shape {:?}, expected a flat one", tensor.dims));
                }
                Ok(tensor.to_tensor::<1>(device))
            };
            let m = take("m")?;
            let v = take("v")?;
            self.moments.insert(path.clone(), Moments { step: *step, m, v });
        }
        Ok(())
    }

    /// Number of Adam steps taken for the parameter at `path` (`prefix/param.path`).
    pub fn step_count(&self, path: &str) -> Option<u64> {
        self.moments.get(path).map(|m| m.step)
    }
}

struct StepMapper<'a> {
    prefix: &'a str,
    path: Vec<String>,
    config: AdamConfig,
    moments: &'a mut BTreeMap<String, Moments>,
    grads: &'a mut GradientsParams,
}

impl ModuleMapper for StepMapper<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let key = format!("{}/{}", self.prefix, self.path.join("."));
        let is_autodiff = tensor.is_autodiff();
        let require_grad = tensor.is_require_grad();
        let value = tensor.inner();
        let dims = value.dims();
        let n = value.shape().num_elements();
        let grad = grad.inner().reshape([n]);
        let AdamConfig { lr, beta1, beta2, eps } = self.config;
        let moments = self.moments.entry(key).or_insert_with(|| Moments {
            step: 0,
            m: Tensor::zeros([n], &grad.device()),
            v: Tensor::zeros([n], &grad.device()),
        });
        moments.step += 1;
        let t = moments.step as i32;
        let bias_correction1 = 1.0 - beta1.powi(t);
        let bias_correction2 = 1.0 - beta2.powi(t);
        let mut updated = if crate::device::on_flex(&value.device()) {
            let constants = StepConstants::new(self.config, bias_correction1, bias_correction2);
            fused_step_flex(moments, value.reshape([n]), grad, constants).reshape(dims)
        } else {
            moments.m = moments.m.clone().mul_scalar(beta1).add(grad.clone().mul_scalar(1.0 - beta1));
            moments.v = moments.v.clone().mul_scalar(beta2).add(grad.square().mul_scalar(1.0 - beta2));
            let denom = moments.v.clone().sqrt().div_scalar(bias_correction2.sqrt()).add_scalar(eps);
            let update = moments.m.clone().div(denom).mul_scalar(lr / bias_correction1);
            value.reshape([n]).sub(update).reshape(dims)
        };
        if is_autodiff {
            updated = Tensor::from_inner(updated);
            if require_grad {
                updated = updated.require_grad();
            }
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

/// One step's scalars, as f32 exactly as Burn's scalar ops would convert them.
#[derive(Clone, Copy)]
struct StepConstants {
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    sqrt_bias_correction2: f32,
    eps: f32,
    step_size: f32,
}

impl StepConstants {
    fn new(config: AdamConfig, bias_correction1: f64, bias_correction2: f64) -> StepConstants {
        let AdamConfig { lr, beta1, beta2, eps } = config;
        StepConstants {
            beta1: beta1 as f32,
            one_minus_beta1: (1.0 - beta1) as f32,
            beta2: beta2 as f32,
            one_minus_beta2: (1.0 - beta2) as f32,
            sqrt_bias_correction2: bias_correction2.sqrt() as f32,
            eps: eps as f32,
            step_size: (lr / bias_correction1) as f32,
        }
    }
}

/// The Adam step on the flex device as one pass over the parameter, both moments and the
/// gradient, in place (flex hands a uniquely owned tensor's buffer over without a copy), instead
/// of the 13 tensor ops of the generic path, each a pass over memory: about 40% of a batch-64
/// update's non-convolution time was Adam. Every element is computed with the same f32 operations
/// in the same order as the generic path, so the two agree bit for bit.
fn fused_step_flex(moments: &mut Moments, value: Tensor<1>, grad: Tensor<1>, c: StepConstants) -> Tensor<1> {
    let device = value.device();
    let zeros = || Tensor::<1>::zeros([0], &device);
    let mut m = std::mem::replace(&mut moments.m, zeros()).into_data();
    let mut v = std::mem::replace(&mut moments.v, zeros()).into_data();
    let mut p = value.into_data();
    let g = grad.into_data();
    {
        let (m, v, p) = (m.as_mut_slice::<f32>().expect("f32"), v.as_mut_slice::<f32>().expect("f32"), p.as_mut_slice::<f32>().expect("f32"));
        let g = g.as_slice::<f32>().expect("f32");
        const BLOCK: usize = 1 << 14;
        p.par_chunks_mut(BLOCK).zip(m.par_chunks_mut(BLOCK)).zip(v.par_chunks_mut(BLOCK)).zip(g.par_chunks(BLOCK)).for_each(
            |(((p, m), v), g)| {
                for (((p, m), v), &g) in p.iter_mut().zip(m).zip(v).zip(g) {
                    *m = *m * c.beta1 + g * c.one_minus_beta1;
                    *v = *v * c.beta2 + g * g * c.one_minus_beta2;
                    let denom = v.sqrt() / c.sqrt_bias_correction2 + c.eps;
                    *p -= *m / denom * c.step_size;
                }
            },
        );
    }
    moments.m = Tensor::from_data(m, &device);
    moments.v = Tensor::from_data(v, &device);
    Tensor::from_data(p, &device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[derive(Module, Debug)]
    struct Scalar {
        w: Param<Tensor<1>>,
    }

    /// Two Adam steps on f(w) = sum(w^2 / 2) (gradient w) against PyTorch's formulas by hand.
    #[test]
    fn matches_pytorch_by_hand() {
        let device = Device::flex().autodiff();
        let mut module = Scalar { w: Param::from_data(TensorData::new(vec![1.0f32, -2.0], [2]), &device) };
        let config = AdamConfig { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8 };
        let mut adam = Adam::new(config);
        let mut w = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for t in 1..=2 {
            let loss = module.w.val().square().sum().div_scalar(2.0);
            let mut grads = loss.backward();
            let mut params = GradientsParams::from_module(&mut grads, &module);
            module = adam.step("scalar", module, &mut params);
            for i in 0..2 {
                let g = w[i];
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let step = 0.1 / (1.0 - 0.9f64.powi(t));
                w[i] -= step * m[i] / (v[i].sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-8);
            }
            let got: Vec<f32> = module.w.val().into_data().try_to_vec().unwrap();
            for i in 0..2 {
                assert!((f64::from(got[i]) - w[i]).abs() < 1e-6, "step {t}: {got:?} vs {w:?}");
            }
        }
        assert_eq!(adam.step_count("scalar/w"), Some(2));
        assert!(module.w.val().is_require_grad());
    }

    /// The fused flex step gives, bit for bit, what Burn's tensor ops give for the same formulas
    /// (the generic path other devices take), over several steps of a large parameter.
    #[test]
    fn fused_flex_step_equals_the_tensor_ops() {
        let device = Device::flex();
        let n = 40_000;
        let tensor = |salt: usize| {
            let values: Vec<f32> = (0..n).map(|i| (((i + salt) * 2654435761usize) >> 16 & 0xffff) as f32 / 32768.0 - 1.0).collect();
            Tensor::<1>::from_data(TensorData::new(values, [n]), &device)
        };
        let config = AdamConfig::new(1e-4, 1e-8);
        let AdamConfig { lr, beta1, beta2, eps } = config;
        let mut fused = Moments { step: 0, m: Tensor::zeros([n], &device), v: Tensor::zeros([n], &device) };
        let (mut m, mut v) = (Tensor::<1>::zeros([n], &device), Tensor::<1>::zeros([n], &device));
        let (mut p_fused, mut p_ops) = (tensor(0), tensor(0));
        for t in 1..=3 {
            let grad = tensor(t);
            let (bc1, bc2) = (1.0 - beta1.powi(t as i32), 1.0 - beta2.powi(t as i32));
            p_fused = fused_step_flex(&mut fused, p_fused, grad.clone(), StepConstants::new(config, bc1, bc2));
            m = m.mul_scalar(beta1).add(grad.clone().mul_scalar(1.0 - beta1));
            v = v.mul_scalar(beta2).add(grad.square().mul_scalar(1.0 - beta2));
            let denom = v.clone().sqrt().div_scalar(bc2.sqrt()).add_scalar(eps);
            p_ops = p_ops.sub(m.clone().div(denom).mul_scalar(lr / bc1));
            for (name, a, b) in [("param", &p_fused, &p_ops), ("m", &fused.m, &m), ("v", &fused.v, &v)] {
                let (a, b): (Vec<f32>, Vec<f32>) = (a.to_data().try_to_vec().unwrap(), b.to_data().try_to_vec().unwrap());
                assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "step {t}: {name} differs");
            }
        }
    }
}
