//! The state of an agent (or of an exploration method) as named host tensors and JSON values,
//! and the [safetensors](https://huggingface.co/docs/safetensors) files that store it.
//!
//! A record has three parts: the *weights* (every network parameter and state tensor such as
//! DRND's input statistics), the *optimizer* moments, and small JSON *values* (random streams,
//! step counts). [`Agent::save`](crate::Agent::save) writes the first two as two safetensors
//! files, which Python opens with `safetensors.torch.load_file` or `safetensors.numpy.load_file`,
//! and keeps the values in its JSON manifest.
//!
//! Tensor names are dotted paths that follow the module structure: `{prefix}.{field}.{index}...`,
//! e.g. `critic.q1.layers.0.weight`, `encoder.convs.2.bias`, `cde.decoder.deconvs.0.weight`.
//! Shapes are Burn's: a `Linear` weight is `[in, out]` (the transpose of `torch.nn.Linear`'s),
//! a `Conv2d` weight `[out, in, kh, kw]` and a `ConvTranspose2d` weight `[in, out, kh, kw]` (as in
//! PyTorch), a `LayerNorm`'s scale and shift are `gamma` and `beta` (PyTorch's `weight`, `bias`).
//! All tensors are little-endian f32.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::Module;
use safetensors::tensor::{Dtype, SafeTensors, View};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::adam::Adam;
use crate::error::{Error, Result};
use crate::params::{self, HostTensor};

/// The `__metadata__` entry naming what wrote a safetensors file (`cde-rs <version>`).
const PRODUCER_KEY: &str = "producer";
/// The `__metadata__` entry saying which part of a record a file holds (`weights`, `optimizer`).
const CONTENT_KEY: &str = "content";
/// The `__metadata__` entry describing the shapes, for a reader in another framework.
const LAYOUT_KEY: &str = "layout";
const LAYOUT: &str = "burn: Linear weight [in, out]; Conv2d weight [out, in, kh, kw]; ConvTranspose2d weight \
                      [in, out, kh, kw]; LayerNorm gamma/beta; Adam moments flat";

/// Named tensors and values, the unit a checkpoint is made of. Exploration methods put their
/// networks, optimizer moments and statistics here, under names that start with their own name
/// and a dot (`drnd.predictor...`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateRecord {
    tensors: BTreeMap<String, HostTensor>,
    optimizer: BTreeMap<String, HostTensor>,
    values: BTreeMap<String, serde_json::Value>,
}

/// Which of a record's tensor sets a file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Part {
    /// Network parameters and state tensors.
    Weights,
    /// Optimizer moments.
    Optimizer,
}

impl Part {
    fn name(self) -> &'static str {
        match self {
            Part::Weights => "weights",
            Part::Optimizer => "optimizer",
        }
    }
}

/// The name of Adam's moment `suffix` (`exp_avg`, `exp_avg_sq`, as PyTorch's `Adam.state` calls
/// them) of the parameter the optimizer keys `key` (`encoder/convs.0.weight`), under `prefix`.
fn moment_name(prefix: &str, key: &str, suffix: &str) -> String {
    format!("{prefix}.{}.{suffix}", key.replace('/', "."))
}

impl StateRecord {
    /// An empty record.
    pub fn new() -> StateRecord {
        StateRecord::default()
    }

    /// Stores every float parameter of `module` under `prefix.<path>` (`critic.q1.layers.0.weight`).
    pub fn put_module<M: Module>(&mut self, prefix: &str, module: &M) {
        for (path, tensor) in params::host_params(module) {
            self.tensors.insert(format!("{prefix}.{path}"), tensor);
        }
    }

    /// Rebuilds `module` from the entries under `prefix.`, removing them from the record.
    ///
    /// # Errors
    /// A missing entry or a shape that differs from `module`'s.
    pub fn take_module<M: Module>(&mut self, prefix: &str, module: M) -> Result<M> {
        params::load_params(module, prefix, &mut self.tensors)
            .map_err(|reason| Error::checkpoint(prefix, reason))
    }

    /// Stores one tensor with the weights.
    pub fn put_tensor<const D: usize>(&mut self, name: &str, tensor: burn::tensor::Tensor<D>) {
        self.tensors.insert(name.to_owned(), HostTensor::from_tensor(tensor.inner()));
    }

    /// Removes one tensor and uploads it to `device`.
    ///
    /// # Errors
    /// A missing entry or one of another rank.
    pub fn take_tensor<const D: usize>(&mut self, name: &str, device: &burn::tensor::Device) -> Result<burn::tensor::Tensor<D>> {
        let tensor = self
            .tensors
            .remove(name)
            .ok_or_else(|| Error::checkpoint(name, "the record has no such tensor"))?;
        if tensor.dims.len() != D {
            return Err(Error::checkpoint(name, format!("has shape {:?}, expected rank {D}", tensor.dims)));
        }
        Ok(tensor.to_tensor(device))
    }

    /// Stores a JSON-serialisable value.
    pub fn put_value<T: Serialize>(&mut self, name: &str, value: &T) {
        let value = serde_json::to_value(value).expect("State values should serialize to JSON");
        self.values.insert(name.to_owned(), value);
    }

    /// Removes a value and deserialises it.
    ///
    /// # Errors
    /// A missing entry or one of another type.
    pub fn take_value<T: DeserializeOwned>(&mut self, name: &str) -> Result<T> {
        let value = self
            .values
            .remove(name)
            .ok_or_else(|| Error::checkpoint(name, "the record has no such value"))?;
        serde_json::from_value(value).map_err(|e| Error::checkpoint(name, format!("holds a value of another type: {e}")))
    }

    /// Stores an optimizer's moments with the optimizer tensors, as
    /// `prefix.<parameter path>.exp_avg` and `.exp_avg_sq`, and its step counts as the value
    /// `prefix.steps`.
    pub fn put_adam(&mut self, prefix: &str, adam: &Adam) {
        let (tensors, steps) = adam.export();
        for (key, tensor) in tensors {
            let (path, suffix) = key.rsplit_once('.').expect("Adam keys end in .m or .v");
            let suffix = if suffix == "m" { "exp_avg" } else { "exp_avg_sq" };
            self.optimizer.insert(moment_name(prefix, path, suffix), tensor);
        }
        self.put_value(&format!("{prefix}.steps"), &steps);
    }

    /// Restores an optimizer saved by [`StateRecord::put_adam`]; its moments go to `device`
    /// (the parameters' device, without autodiff).
    ///
    /// # Errors
    /// Missing moments or step counts.
    pub fn take_adam(&mut self, prefix: &str, adam: &mut Adam, device: &burn::tensor::Device) -> Result<()> {
        let steps: BTreeMap<String, u64> = self.take_value(&format!("{prefix}.steps"))?;
        let mut moments = BTreeMap::new();
        for path in steps.keys() {
            for (suffix, name) in [("m", "exp_avg"), ("v", "exp_avg_sq")] {
                if let Some(tensor) = self.optimizer.remove(&moment_name(prefix, path, name)) {
                    moments.insert(format!("{path}.{suffix}"), tensor);
                }
            }
        }
        adam.import(&mut moments, &steps, device).map_err(|reason| Error::checkpoint(prefix, reason))
    }

    /// Names left in the record (after loading, anything here was not expected).
    pub(crate) fn leftover(&self) -> Option<String> {
        if let Some(reason) = params::leftover_error(&self.tensors) {
            return Some(reason);
        }
        if let Some(reason) = params::leftover_error(&self.optimizer) {
            return Some(reason);
        }
        if self.values.is_empty() {
            return None;
        }
        let names: Vec<&str> = self.values.keys().map(String::as_str).collect();
        Some(format!("holds value(s) this agent does not have: {}", names.join(", ")))
    }

    /// The JSON values (kept in the checkpoint's manifest).
    pub(crate) fn values(&self) -> &BTreeMap<String, serde_json::Value> {
        &self.values
    }

    /// A record with these values and no tensors; [`StateRecord::read_part`] adds the tensors.
    pub(crate) fn with_values(values: BTreeMap<String, serde_json::Value>) -> StateRecord {
        StateRecord { values, ..StateRecord::default() }
    }

    /// One part of the record as the bytes of a safetensors file.
    pub(crate) fn safetensors_bytes(&self, part: Part) -> Vec<u8> {
        /// A host tensor as safetensors sees it.
        struct F32View<'a>(&'a HostTensor);
        impl View for F32View<'_> {
            fn dtype(&self) -> Dtype {
                Dtype::F32
            }
            fn shape(&self) -> &[usize] {
                &self.0.dims
            }
            fn data(&self) -> Cow<'_, [u8]> {
                Cow::Owned(self.0.values.iter().flat_map(|v| v.to_le_bytes()).collect())
            }
            fn data_len(&self) -> usize {
                self.0.values.len() * 4
            }
        }
        let tensors = match part {
            Part::Weights => &self.tensors,
            Part::Optimizer => &self.optimizer,
        };
        let metadata = HashMap::from([
            (PRODUCER_KEY.to_owned(), format!("cde-rs {}", env!("CARGO_PKG_VERSION"))),
            (CONTENT_KEY.to_owned(), part.name().to_owned()),
            (LAYOUT_KEY.to_owned(), LAYOUT.to_owned()),
        ]);
        safetensors::serialize(tensors.iter().map(|(name, t)| (name.as_str(), F32View(t))), Some(metadata))
            .expect("Host tensors should serialize: their shapes match their lengths")
    }

    /// Adds the tensors of a safetensors file's bytes (read from `path`, named in errors) to `part`.
    ///
    /// # Errors
    /// Bytes that are not a safetensors file (truncated, damaged header) or a tensor that is not f32.
    pub(crate) fn read_part(&mut self, part: Part, bytes: &[u8], path: &Path) -> Result<()> {
        let bad = |reason: String| Error::checkpoint(path, reason);
        let file = SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("is not a readable safetensors file ({e}); truncated or damaged copy?")))?;
        let target = match part {
            Part::Weights => &mut self.tensors,
            Part::Optimizer => &mut self.optimizer,
        };
        for (name, view) in file.iter() {
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!("tensor `{name}` is {:?}; cde-rs checkpoints hold f32 only", view.dtype())));
            }
            let values = view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect();
            target.insert(name.to_owned(), HostTensor { dims: view.shape().to_vec(), values });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> StateRecord {
        let mut record = StateRecord::new();
        record.tensors.insert("a.w".into(), HostTensor { dims: vec![2, 2], values: vec![1.0, -2.0, 3.5, 0.25] });
        record.tensors.insert("b".into(), HostTensor { dims: vec![1], values: vec![7.0] });
        record.optimizer.insert("opt.a.w.exp_avg".into(), HostTensor { dims: vec![4], values: vec![0.5; 4] });
        record.put_value("count", &42u64);
        record
    }

    #[test]
    fn parts_round_trip_through_safetensors_and_damage_is_named() {
        let original = record();
        let path = Path::new("/run/agent/model.safetensors");
        let mut read = StateRecord::with_values(original.values().clone());
        read.read_part(Part::Weights, &original.safetensors_bytes(Part::Weights), path).unwrap();
        read.read_part(Part::Optimizer, &original.safetensors_bytes(Part::Optimizer), path).unwrap();
        assert_eq!(read, original);
        assert_eq!(read.take_value::<u64>("count").unwrap(), 42);
        assert!(read.take_value::<u64>("count").is_err());

        // What a reader in another framework sees: the names, and what wrote them.
        let bytes = original.safetensors_bytes(Part::Weights);
        let file = SafeTensors::deserialize(&bytes).unwrap();
        let mut names = file.names();
        names.sort();
        assert_eq!(names, ["a.w", "b"]);
        assert_eq!(file.tensor("a.w").unwrap().shape(), [2, 2]);
        let (_, metadata) = SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(metadata.metadata().as_ref().unwrap()[CONTENT_KEY], "weights");

        let err = StateRecord::new().read_part(Part::Weights, &bytes[..bytes.len() - 3], path).unwrap_err().to_string();
        assert!(err.contains("model.safetensors") && err.contains("truncated or damaged"), "{err}");
        let err = StateRecord::new().read_part(Part::Weights, b"not a file", path).unwrap_err().to_string();
        assert!(err.contains("model.safetensors") && err.contains("not a readable safetensors file"), "{err}");
    }

    #[test]
    fn adam_moments_are_named_after_their_parameter() {
        assert_eq!(moment_name("critic_opt", "critic/q1.layers.0.weight", "exp_avg"), "critic_opt.critic.q1.layers.0.weight.exp_avg");
    }
}
