//! Checkpoints: [`Agent::save`] and [`Agent::load`].
//!
//! A checkpoint is a directory of three files:
//!
//! - [`WEIGHTS_FILE`] (`model.safetensors`): every network parameter, named after the module
//!   structure (`encoder.convs.0.weight`, `actor.policy.layers.0.weight`, `critic.q1.layers.0.weight`,
//!   `critic_target.q2.layers.2.bias`, `cde.head.context.weight`, `cde.decoder.deconvs.0.weight`,
//!   `drnd.predictor...`), plus exploration state tensors. Shapes are Burn's (see
//!   [`StateRecord`]): `safetensors.torch.load_file` opens it as it is.
//! - [`OPTIMIZER_FILE`] (`optimizer.safetensors`): the Adam moments, flat, named
//!   `{optimizer}.{parameter}.exp_avg` / `.exp_avg_sq` (`critic_opt.critic.q1.layers.0.weight.exp_avg`).
//! - [`MANIFEST_FILE`] (`agent.json`), written last: the format version, the agent's config and
//!   seed, the update count, the exploration methods, the random streams and Adam step counts, and
//!   the CRC32C of both tensor files. A damaged tensor file fails safetensors' own validation
//!   (truncation, a broken header) or the manifest's checksum (anything else), and the error names
//!   the file.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::agent::Agent;
use crate::config::AgentConfig;
use crate::error::{Error, Result};
use crate::exploration::Exploration;
use crate::record::{Part, StateRecord};
use crate::rng::RngState;

/// Version of the checkpoint layout written by [`Agent::save`]. Format 1 was one `agent.tensors`
/// file of this crate's own; format 2 is the safetensors pair.
const CHECKPOINT_FORMAT: u32 = 2;
/// The checkpoint's manifest: config, counters, random streams, the tensor files' checksums.
pub const MANIFEST_FILE: &str = "agent.json";
/// The checkpoint's network weights (and exploration state tensors), a safetensors file.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The checkpoint's optimizer moments, a safetensors file.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// The checkpoint manifest ([`MANIFEST_FILE`]).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format: u32,
    crate_version: String,
    config: AgentConfig,
    seed: u64,
    num_updates: u64,
    explorations: Vec<String>,
    /// CRC32C of [`WEIGHTS_FILE`].
    weights_crc32c: u32,
    /// CRC32C of [`OPTIMIZER_FILE`].
    optimizer_crc32c: u32,
    /// The record's JSON values: random streams, Adam step counts, exploration statistics.
    values: BTreeMap<String, serde_json::Value>,
}

impl Agent {
    /// Writes a checkpoint into `dir` (created if needed): [`WEIGHTS_FILE`] and
    /// [`OPTIMIZER_FILE`] (safetensors), then [`MANIFEST_FILE`]. Each file is written to a
    /// temporary name, synced, then renamed; the manifest last, so a crash leaves the previous
    /// checkpoint or a detectable mismatch, never a silently mixed one.
    ///
    /// # Errors
    /// File-system errors, naming the file.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|source| Error::Io { path: dir.to_owned(), source })?;
        let record = self.record()?;
        let mut crcs = [0u32; 2];
        for (crc, (part, file)) in crcs.iter_mut().zip([(Part::Weights, WEIGHTS_FILE), (Part::Optimizer, OPTIMIZER_FILE)]) {
            let bytes = record.safetensors_bytes(part);
            *crc = crc32c::crc32c(&bytes);
            write_atomically(&dir.join(file), &bytes)?;
        }
        let manifest = Manifest {
            format: CHECKPOINT_FORMAT,
            crate_version: env!("CARGO_PKG_VERSION").to_owned(),
            config: self.config.clone(),
            seed: self.seed,
            num_updates: self.num_updates,
            explorations: self.explorations.iter().map(|e| e.name().to_owned()).collect(),
            weights_crc32c: crcs[0],
            optimizer_crc32c: crcs[1],
            values: record.values().clone(),
        };
        let text = serde_json::to_string_pretty(&manifest).expect("The manifest should serialize");
        write_atomically(&dir.join(MANIFEST_FILE), text.as_bytes())
    }

    /// Everything a checkpoint holds but the manifest's own fields.
    fn record(&self) -> Result<StateRecord> {
        let mut record = StateRecord::new();
        record.put_module("encoder", &self.encoder);
        record.put_module("actor", &self.actor);
        record.put_module("critic", &self.critic);
        record.put_module("critic_target", &self.critic_target);
        if let Some(model) = &self.concept {
            record.put_module("cde.head", &model.head);
            record.put_module("cde.decoder", &model.decoder);
        }
        record.put_adam("encoder_opt", &self.encoder_opt);
        record.put_adam("actor_opt", &self.actor_opt);
        record.put_adam("critic_opt", &self.critic_opt);
        record.put_adam("decoder_opt", &self.decoder_opt);
        record.put_value("agent.rng", &RngState::of(&self.rng));
        for exploration in &self.explorations {
            exploration.save_state(&mut record)?;
        }
        Ok(record)
    }

    /// Loads a checkpoint written by [`Agent::save`] onto `device`: the same networks, optimizer
    /// states, counters and random state, so training resumes exactly and acting gives the same
    /// actions. For deployment, act with `eval_mode = true` (CDE then needs no masks).
    ///
    /// # Errors
    /// A missing, corrupt or mismatched file, or a checkpoint in another format (format 1, from
    /// before safetensors); the error names the file, what is wrong and what to do.
    pub fn load(dir: impl AsRef<Path>, device: &Device) -> Result<Agent> {
        Agent::load_with_explorations(dir, device, Vec::new())
    }

    /// [`Agent::load`] for an agent built with [`Agent::with_explorations`]: pass fresh instances
    /// of the same extra methods; their state is restored from the checkpoint.
    ///
    /// # Errors
    /// As [`Agent::load`], and extra methods that differ from the saved ones.
    pub fn load_with_explorations(
        dir: impl AsRef<Path>,
        device: &Device,
        extra: Vec<Box<dyn Exploration>>,
    ) -> Result<Agent> {
        let dir = dir.as_ref();
        let (manifest, manifest_path) = read_valid_manifest(dir)?;
        let mut agent = Agent::with_explorations(manifest.config.clone(), device, manifest.seed, extra)?;
        let names: Vec<String> = agent.explorations.iter().map(|e| e.name().to_owned()).collect();
        if names != manifest.explorations {
            return Err(Error::checkpoint(
                &manifest_path,
                format!("was saved with exploration methods {:?} but this agent has {names:?}", manifest.explorations),
            ));
        }
        let mut record = StateRecord::with_values(manifest.values);
        for (part, file, expected) in
            [(Part::Weights, WEIGHTS_FILE, manifest.weights_crc32c), (Part::Optimizer, OPTIMIZER_FILE, manifest.optimizer_crc32c)]
        {
            read_tensor_file(&mut record, part, &dir.join(file), expected, &manifest_path)?;
        }
        agent.restore(&mut record).map_err(|e| at_file(e, &dir.join(WEIGHTS_FILE)))?;
        agent.num_updates = manifest.num_updates;
        Ok(agent)
    }

    fn restore(&mut self, record: &mut StateRecord) -> Result<()> {
        self.encoder = record.take_module("encoder", self.encoder.clone())?;
        self.actor = record.take_module("actor", self.actor.clone())?;
        self.critic = record.take_module("critic", self.critic.clone())?;
        self.critic_target = record.take_module("critic_target", self.critic_target.clone())?;
        if let Some(model) = self.concept.as_mut() {
            model.head = record.take_module("cde.head", model.head.clone())?;
            model.decoder = record.take_module("cde.decoder", model.decoder.clone())?;
        }
        let device = self.device.clone();
        record.take_adam("encoder_opt", &mut self.encoder_opt, &device)?;
        record.take_adam("actor_opt", &mut self.actor_opt, &device)?;
        record.take_adam("critic_opt", &mut self.critic_opt, &device)?;
        record.take_adam("decoder_opt", &mut self.decoder_opt, &device)?;
        let rng: RngState = record.take_value("agent.rng")?;
        self.rng = rng.restore().map_err(|reason| Error::checkpoint("agent.rng", reason))?;
        for exploration in &mut self.explorations {
            exploration.load_state(record)?;
        }
        if let Some(reason) = record.leftover() {
            return Err(Error::checkpoint("", reason));
        }
        Ok(())
    }
}

/// The config and the weights of checkpoint `dir`, and nothing else: its manifest read and its
/// config validated as [`Agent::load`] does, [`WEIGHTS_FILE`] checked against the manifest's
/// CRC32C; the optimizer file is not read. What [`crate::Policy::load`] builds on.
pub(crate) fn read_weights(dir: &Path) -> Result<(AgentConfig, StateRecord)> {
    let (manifest, manifest_path) = read_valid_manifest(dir)?;
    let mut record = StateRecord::new();
    read_tensor_file(&mut record, Part::Weights, &dir.join(WEIGHTS_FILE), manifest.weights_crc32c, &manifest_path)?;
    Ok((manifest.config, record))
}

/// A fingerprint of a checkpoint tensor file's numbers ([`WEIGHTS_FILE`], [`OPTIMIZER_FILE`]):
/// the CRC32C of every tensor's name and data, in name order. The file's own bytes are none, as
/// its header may list the tensors in another order from one save to the next.
pub fn tensors_crc32c(bytes: &[u8]) -> Result<u32> {
    let file = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| Error::checkpoint("", format!("is not a safetensors file: {e}")))?;
    let mut tensors = file.tensors();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(tensors.iter().fold(0, |crc, (name, view)| crc32c::crc32c_append(crc32c::crc32c_append(crc, name.as_bytes()), view.data())))
}

/// The manifest of checkpoint `dir`, with a valid config, and its path.
fn read_valid_manifest(dir: &Path) -> Result<(Manifest, std::path::PathBuf)> {
    let manifest_path = dir.join(MANIFEST_FILE);
    let manifest = read_manifest(&manifest_path, dir)?;
    manifest.config.validate().map_err(|e| Error::checkpoint(&manifest_path, format!("holds an invalid config: {e}")))?;
    Ok((manifest, manifest_path))
}

/// Adds the tensors of the safetensors file at `path` to `part` of `record`, refusing a file
/// whose CRC32C is not the `expected` one the manifest at `manifest_path` holds.
fn read_tensor_file(record: &mut StateRecord, part: Part, path: &Path, expected: u32, manifest_path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_owned(), source })?;
    record.read_part(part, &bytes, path)?;
    let crc = crc32c::crc32c(&bytes);
    if crc != expected {
        return Err(Error::checkpoint(
            path,
            format!(
                "does not match {}: its CRC32C is {crc:08x}, the manifest expects {expected:08x} (a damaged \
                 copy, or a file from another checkpoint or an interrupted save)",
                manifest_path.display()
            ),
        ));
    }
    Ok(())
}

/// Reads and checks the manifest at `path` (in checkpoint directory `dir`); a manifest of another
/// format is refused with what to do about it.
fn read_manifest(path: &Path, dir: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        Error::checkpoint(path, format!("cannot be read ({e}); is `{}` a checkpoint directory?", dir.display()))
    })?;
    let invalid = |e: serde_json::Error| Error::checkpoint(path, format!("is not a valid manifest: {e}"));
    /// The one field every format shares.
    #[derive(Deserialize)]
    struct Format {
        format: u32,
    }
    let Format { format } = serde_json::from_str(&text).map_err(invalid)?;
    match format {
        CHECKPOINT_FORMAT => serde_json::from_str(&text).map_err(invalid),
        1 => Err(Error::checkpoint(
            path,
            format!(
                "is checkpoint format 1 (one `agent.tensors` file), which this build no longer reads: it writes and reads \
                 format {CHECKPOINT_FORMAT} ({WEIGHTS_FILE} and {OPTIMIZER_FILE}). Resume or evaluate this run with the cde-rs \
                 build that wrote it (crate version 0.1.0 before safetensors checkpoints), or start the run again"
            ),
        )),
        other => Err(Error::checkpoint(
            path,
            format!("has checkpoint format {other} but this build reads format {CHECKPOINT_FORMAT}; load it with the build that wrote it"),
        )),
    }
}

/// Puts a record-level error (named by its tensor group) under the file it came from.
pub(crate) fn at_file(error: Error, file: &Path) -> Error {
    match error {
        Error::Checkpoint { path, reason } if path.as_os_str().is_empty() => Error::checkpoint(file, reason),
        Error::Checkpoint { path, reason } => Error::checkpoint(file, format!("`{}` {reason}", path.display())),
        other => other,
    }
}

/// [`cde_core::write_atomic`], with this crate's error.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    cde_core::write_atomic(path, bytes).map_err(|source| Error::Io { path: path.to_owned(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DeviceKind, Method, burn_device};

    #[test]
    fn weights_are_named_after_the_modules() {
        let mut config = AgentConfig {
            method: Method::Cde,
            image_size: 20,
            frame_stack: 2,
            num_filters: 4,
            feature_dim: 8,
            hidden_dim: 16,
            ..AgentConfig::default()
        };
        config.cde.embedding_dim = 6;
        let agent = Agent::new(config, &burn_device(DeviceKind::Flex).unwrap(), 3).unwrap();
        let record = agent.record().unwrap();
        let bytes = record.safetensors_bytes(Part::Weights);
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let names = file.names();
        for name in ["encoder.convs.0.weight", "critic.q1.layers.0.weight", "critic_target.q2.layers.2.bias", "cde.decoder.deconvs.0.weight"] {
            assert!(names.contains(&name), "{name} is missing from {names:?}");
        }
        assert!(names.iter().all(|n| !n.contains('/')), "{names:?}");
    }
}
