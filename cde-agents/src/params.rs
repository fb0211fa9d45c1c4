//! Walking a module's parameters by path (`convs.0.weight`): the one mechanism behind the target
//! network's EMA, the optimizers' state and the checkpoints, so all three key parameters the same
//! stable way (Burn's `ParamId`s are fresh on every construction and never reach a file).

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::Error;

/// One parameter read back to the CPU: its shape and values (row-major f32).
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    /// Shape.
    pub dims: Vec<usize>,
    /// Values, row-major.
    pub values: Vec<f32>,
}

impl HostTensor {
    /// Reads a tensor back from its device.
    pub fn from_tensor<const D: usize>(tensor: Tensor<D>) -> HostTensor {
        let dims = tensor.dims().to_vec();
        let values = tensor
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("Float tensors should convert to f32");
        HostTensor { dims, values }
    }

    /// Uploads it to `device` as a rank-`D` tensor; the caller has checked the rank.
    pub fn to_tensor<const D: usize>(&self, device: &Device) -> Tensor<D> {
        Tensor::from_data(TensorData::new(self.values.clone(), self.dims.clone()), device)
    }
}

fn joined(path: &[String]) -> String {
    path.join(".")
}

/// Every float parameter of `module`, keyed by its path, as flat tensors on their own device
/// (without autodiff).
pub(crate) fn flat_params<M: Module>(module: &M) -> BTreeMap<String, Tensor<1>> {
    struct Collect {
        path: Vec<String>,
        out: BTreeMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val().inner();
            let n = value.shape().num_elements();
            self.out.insert(joined(&self.path), value.reshape([n]));
        }
    }
    let mut collect = Collect { path: Vec::new(), out: BTreeMap::new() };
    module.visit(&mut collect);
    collect.out
}

/// Every float parameter of `module`, keyed by path, read back to the CPU.
pub(crate) fn host_params<M: Module>(module: &M) -> BTreeMap<String, HostTensor> {
    struct Collect {
        path: Vec<String>,
        out: BTreeMap<String, HostTensor>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.insert(joined(&self.path), HostTensor::from_tensor(param.val().inner()));
        }
    }
    let mut collect = Collect { path: Vec::new(), out: BTreeMap::new() };
    module.visit(&mut collect);
    collect.out
}

/// Rebuilds `module` with the values in `source` (keyed by path, under `prefix.`), keeping its
/// parameter ids and gradient settings. Used entries are removed from `source`; a missing entry or
/// a shape mismatch is an error naming the parameter.
pub(crate) fn load_params<M: Module>(
    module: M,
    prefix: &str,
    source: &mut BTreeMap<String, HostTensor>,
) -> std::result::Result<M, String> {
    struct Load<'a> {
        prefix: &'a str,
        path: Vec<String>,
        source: &'a mut BTreeMap<String, HostTensor>,
        error: Option<String>,
    }
    impl ModuleMapper for Load<'_> {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            if self.error.is_some() {
                return param;
            }
            let key = format!("{}.{}", self.prefix, joined(&self.path));
            let (id, tensor, mapper) = param.consume();
            let Some(stored) = self.source.remove(&key) else {
                self.error = Some(format!("has no tensor `{key}` (saved by another method or version?)"));
                return Param::from_mapped_value(id, tensor, mapper);
            };
            let dims = tensor.dims().to_vec();
            if stored.dims != dims || stored.values.len() != dims.iter().product::<usize>() {
                self.error = Some(format!(
                    "tensor `{key}` has shape {:?} in the file but {:?} in this agent (saved with \
                     another config: method, image size, frame stack or widths?)",
                    stored.dims, dims
                ));
                return Param::from_mapped_value(id, tensor, mapper);
            }
            let device = tensor.device();
            let is_autodiff = tensor.is_autodiff();
            let require_grad = tensor.is_require_grad();
            let mut value: Tensor<D> = stored.to_tensor(&device.without_autodiff());
            if is_autodiff {
                value = Tensor::from_inner(value);
                if require_grad {
                    value = value.require_grad();
                }
            }
            Param::from_mapped_value(id, value, mapper)
        }
    }
    let mut load = Load { prefix, path: Vec::new(), source, error: None };
    let module = module.map(&mut load);
    match load.error {
        None => Ok(module),
        Some(error) => Err(error),
    }
}

/// DrQ-v2's `soft_update_params`: `target = tau * online + (1 - tau) * target`, parameter by
/// parameter (matched by path). `target` lives on a device without autodiff; `online` may train.
///
/// # Panics
///
/// If the two modules do not have the same parameters (a broken invariant: the target is built
/// from the same config as the online network).
pub fn soft_update<M: Module>(target: M, online: &M, tau: f64) -> M {
    struct Blend {
        path: Vec<String>,
        online: BTreeMap<String, Tensor<1>>,
        tau: f64,
    }
    impl ModuleMapper for Blend {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let key = joined(&self.path);
            let online = self
                .online
                .remove(&key)
                .unwrap_or_else(|| panic!("target parameter `{key}` has no online counterpart"));
            let (id, target, mapper) = param.consume();
            let dims = target.dims();
            let blended = online
                .reshape(dims)
                .mul_scalar(self.tau)
                .add(target.inner().mul_scalar(1.0 - self.tau));
            Param::from_mapped_value(id, blended, mapper)
        }
    }
    let mut blend = Blend { path: Vec::new(), online: flat_params(online), tau };
    target.map(&mut blend)
}

/// Checks that a module loaded every parameter and that nothing else is left under `prefix`.
pub(crate) fn leftover_error(source: &BTreeMap<String, HostTensor>) -> Option<String> {
    if source.is_empty() {
        return None;
    }
    let names: Vec<&str> = source.keys().take(5).map(String::as_str).collect();
    Some(format!(
        "holds {} tensor(s) this agent does not have ({}{}); it was saved by another method or config",
        source.len(),
        names.join(", "),
        if source.len() > names.len() { ", ..." } else { "" }
    ))
}

pub(crate) fn non_finite(what: &str, value: f64, update: u64) -> Error {
    Error::NonFinite { what: what.to_owned(), value, update }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Pair {
        first: Linear,
        second: Linear,
    }

    fn constant_pair(value: f32, device: &Device) -> Pair {
        let linear = |d_in, d_out| {
            let mut layer = LinearConfig::new(d_in, d_out).init(device);
            layer.weight = Param::from_data(
                TensorData::new(vec![value; d_in * d_out], [d_in, d_out]),
                device,
            );
            layer.bias = Some(Param::from_data(TensorData::new(vec![value; d_out], [d_out]), device));
            layer
        };
        Pair { first: linear(3, 2), second: linear(2, 1) }
    }

    #[test]
    fn soft_update_is_drqv2_arithmetic() {
        let device = Device::flex();
        let online = constant_pair(3.0, &device.clone().autodiff());
        let target = constant_pair(1.0, &device);
        let blended = soft_update(target, &online, 0.01);
        for (path, tensor) in host_params(&blended) {
            for value in tensor.values {
                assert!((value - 1.02).abs() < 1e-6, "{path}: {value}");
            }
        }
        let copied = soft_update(blended, &online, 1.0);
        assert!(host_params(&copied).values().all(|t| t.values.iter().all(|v| *v == 3.0)));
        let kept = soft_update(constant_pair(5.0, &device), &online, 1e-12);
        assert!(host_params(&kept).values().all(|t| t.values.iter().all(|v| (*v - 5.0).abs() < 1e-5)));
    }

    #[test]
    fn params_round_trip_by_path() {
        let device = Device::flex();
        let source_pair = constant_pair(2.5, &device);
        let mut entries: BTreeMap<String, HostTensor> = host_params(&source_pair)
            .into_iter()
            .map(|(k, v)| (format!("pair.{k}"), v))
            .collect();
        assert!(entries.contains_key("pair.first.weight"));
        assert!(entries.contains_key("pair.second.bias"));
        let loaded = load_params(constant_pair(0.0, &device), "pair", &mut entries).unwrap();
        assert!(entries.is_empty());
        assert_eq!(host_params(&loaded), host_params(&source_pair));

        let mut wrong: BTreeMap<String, HostTensor> = host_params(&source_pair)
            .into_iter()
            .map(|(k, v)| (format!("pair.{k}"), v))
            .collect();
        wrong.get_mut("pair.first.weight").unwrap().dims = vec![2, 3];
        let err = load_params(constant_pair(0.0, &device), "pair", &mut wrong).unwrap_err();
        assert!(err.contains("pair.first.weight") && err.contains("[2, 3]"), "{err}");
    }
}
