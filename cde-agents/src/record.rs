//! The state of an agent (or of an exploration method) as named host tensors and JSON values,
//! and the tensor file that stores it: a header naming every tensor and its shape, the f32 data,
//! and a CRC32C of everything before it, so a truncated or corrupt file is refused with its name.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use burn::module::Module;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::adam::Adam;
use crate::error::{Error, Result};
use crate::params::{self, HostTensor};

/// The first bytes of every tensor file.
const MAGIC: &[u8; 16] = b"CDE-RS-TENSORS\x00\x01";

/// Named tensors and values, the unit a checkpoint is made of. Exploration methods put their
/// networks, optimizer moments and statistics here under their own name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateRecord {
    tensors: BTreeMap<String, HostTensor>,
    values: BTreeMap<String, serde_json::Value>,
}

impl StateRecord {
    /// An empty record.
    pub fn new() -> StateRecord {
        StateRecord::default()
    }

    /// Stores every float parameter of `module` under `prefix/<path>`.
    pub fn put_module<M: Module>(&mut self, prefix: &str, module: &M) {
        for (path, tensor) in params::host_params(module) {
            self.tensors.insert(format!("{prefix}/{path}"), tensor);
        }
    }

    /// Rebuilds `module` from the entries under `prefix/`, removing them from the record.
    ///
    /// # Errors
    /// A missing entry or a shape that differs from `module`'s.
    pub fn take_module<M: Module>(&mut self, prefix: &str, module: M) -> Result<M> {
        params::load_params(module, prefix, &mut self.tensors)
            .map_err(|reason| Error::checkpoint(prefix, reason))
    }

    /// Stores one tensor.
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

    /// Stores an optimizer's moments and step counts under `prefix/`.
    pub fn put_adam(&mut self, prefix: &str, adam: &Adam) {
        let (tensors, steps) = adam.export();
        for (key, tensor) in tensors {
            self.tensors.insert(format!("{prefix}/{key}"), tensor);
        }
        self.put_value(&format!("{prefix}/steps"), &steps);
    }

    /// Restores an optimizer saved by [`StateRecord::put_adam`]; its moments go to `device`
    /// (the parameters' device, without autodiff).
    ///
    /// # Errors
    /// Missing moments or step counts.
    pub fn take_adam(&mut self, prefix: &str, adam: &mut Adam, device: &burn::tensor::Device) -> Result<()> {
        let steps: BTreeMap<String, u64> = self.take_value(&format!("{prefix}/steps"))?;
        let mut moments = BTreeMap::new();
        for path in steps.keys() {
            for suffix in ["m", "v"] {
                let key = format!("{path}.{suffix}");
                if let Some(tensor) = self.tensors.remove(&format!("{prefix}/{key}")) {
                    moments.insert(key, tensor);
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
        if self.values.is_empty() {
            return None;
        }
        let names: Vec<&str> = self.values.keys().map(String::as_str).collect();
        Some(format!("holds value(s) this agent does not have: {}", names.join(", ")))
    }

    /// Writes the record to `path` (not atomically; see [`crate::Agent::save`]) and returns the
    /// file's CRC32C.
    pub(crate) fn write(&self, path: &Path) -> Result<u32> {
        #[derive(Serialize)]
        struct Entry<'a> {
            name: &'a str,
            dims: &'a [usize],
        }
        #[derive(Serialize)]
        struct Header<'a> {
            tensors: Vec<Entry<'a>>,
            values: &'a BTreeMap<String, serde_json::Value>,
        }
        let header = Header {
            tensors: self.tensors.iter().map(|(name, t)| Entry { name, dims: &t.dims }).collect(),
            values: &self.values,
        };
        let header = serde_json::to_vec(&header).expect("The record header should serialize");
        let data_len: usize = self.tensors.values().map(|t| t.values.len() * 4).sum();
        let mut bytes = Vec::with_capacity(MAGIC.len() + 8 + header.len() + data_len + 4);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&header);
        for tensor in self.tensors.values() {
            for value in &tensor.values {
                bytes.extend_from_slice(&value.to_le_bytes());
            }
        }
        let crc = crc32c::crc32c(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        let io = |source| Error::Io { path: path.to_owned(), source };
        let mut file = std::fs::File::create(path).map_err(io)?;
        file.write_all(&bytes).map_err(io)?;
        file.sync_all().map_err(io)?;
        Ok(crc)
    }

    /// Reads a record written by [`StateRecord::write`], checking its length and CRC32C; returns it
    /// with the CRC.
    pub(crate) fn read(path: &Path) -> Result<(StateRecord, u32)> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_owned(), source })?;
        let bad = |reason: String| Error::checkpoint(path, reason);
        if bytes.len() < MAGIC.len() + 12 || &bytes[..MAGIC.len()] != MAGIC {
            return Err(bad("is not a cde-agents tensor file (wrong magic bytes or too short)".to_owned()));
        }
        let (body, crc_bytes) = bytes.split_at(bytes.len() - 4);
        let stored_crc = u32::from_le_bytes(crc_bytes.try_into().expect("4 bytes"));
        let crc = crc32c::crc32c(body);
        if crc != stored_crc {
            return Err(bad(format!(
                "is corrupt: its CRC32C is {crc:08x} but the file says {stored_crc:08x} (truncated or damaged \
                 copy?)"
            )));
        }
        let mut offset = MAGIC.len();
        let header_len = u64::from_le_bytes(body[offset..offset + 8].try_into().expect("8 bytes")) as usize;
        offset += 8;
        if header_len > body.len() - offset {
            return Err(bad(format!("claims a {header_len}-byte header but holds {} bytes", body.len() - offset)));
        }
        #[derive(serde::Deserialize)]
        struct Entry {
            name: String,
            dims: Vec<usize>,
        }
        #[derive(serde::Deserialize)]
        struct Header {
            tensors: Vec<Entry>,
            values: BTreeMap<String, serde_json::Value>,
        }
        let header: Header = serde_json::from_slice(&body[offset..offset + header_len])
            .map_err(|e| bad(format!("has an unreadable header: {e}")))?;
        offset += header_len;
        let mut tensors = BTreeMap::new();
        for entry in header.tensors {
            let len = entry.dims.iter().product::<usize>();
            let end = offset + len * 4;
            if end > body.len() {
                return Err(bad(format!("ends inside tensor `{}` ({:?})", entry.name, entry.dims)));
            }
            let values = body[offset..end]
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                .collect();
            offset = end;
            tensors.insert(entry.name, HostTensor { dims: entry.dims, values });
        }
        if offset != body.len() {
            return Err(bad(format!("has {} bytes after its last tensor", body.len() - offset)));
        }
        Ok((StateRecord { tensors, values: header.values }, crc))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> StateRecord {
        let mut record = StateRecord::new();
        record.tensors.insert("a/w".into(), HostTensor { dims: vec![2, 2], values: vec![1.0, -2.0, 3.5, 0.25] });
        record.tensors.insert("b".into(), HostTensor { dims: vec![1], values: vec![7.0] });
        record.put_value("count", &42u64);
        record
    }

    #[test]
    fn round_trips_and_detects_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.bin");
        let crc = record().write(&path).unwrap();
        let (mut read, read_crc) = StateRecord::read(&path).unwrap();
        assert_eq!(read, record());
        assert_eq!(crc, read_crc);
        assert_eq!(read.take_value::<u64>("count").unwrap(), 42);
        assert!(read.take_value::<u64>("count").is_err());

        let mut bytes = std::fs::read(&path).unwrap();
        let middle = bytes.len() / 2;
        bytes[middle] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let err = StateRecord::read(&path).unwrap_err().to_string();
        assert!(err.contains("t.bin") && err.contains("corrupt"), "{err}");

        std::fs::write(&path, &bytes[..10]).unwrap();
        let err = StateRecord::read(&path).unwrap_err().to_string();
        assert!(err.contains("not a cde-agents tensor file"), "{err}");
    }
}
