//! The whole configuration of a training run, as one TOML file with three sections:
//! `[run]` (the loop: task, steps, masks, replay; `cde_core::RunConfig`), `[agent]` (the learner:
//! method and every DrQ-v2 / CDE / DRND knob; `cde_agents::AgentConfig`) and `[env]` (physics,
//! control and camera; `cde_envs::EnvConfig`).
//!
//! Layers, later ones winning: a preset (`paper`, the default, or `quick`), then `--config FILE`,
//! then the named flags (`--task`, `--method`, ...), then `key=value` overrides
//! (`agent.lr=3e-4`, `run.mask_source=noise:0.1`, `env.terminate_on_success=true`).

use std::path::Path;

use anyhow::{Context, Result, bail};
use cde_agents::{AgentConfig, Method};
use cde_core::{RunConfig, TaskSpec};
use cde_envs::EnvConfig;
use serde::{Deserialize, Serialize};

/// Everything a run needs; written to `RUN_DIR/config.toml` before the first step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The loop: task, seed, device, step counts, evaluation, replay, masks.
    pub run: RunConfig,
    /// The learner.
    pub agent: AgentConfig,
    /// The environment.
    pub env: EnvConfig,
}

/// Named starting points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The paper's settings: 3e5 frames, batch 256, evaluation every 10k frames (days on a CPU).
    Paper,
    /// A few minutes on a laptop CPU: 600 frames of 100-step episodes, batch 16, two evaluations
    /// of 2 episodes. It exercises every artifact of a real run, not the learning.
    Quick,
}

impl TrainConfig {
    /// The preset's config for CDE on Microwave with ground-truth masks.
    pub fn preset(preset: Preset) -> TrainConfig {
        let mut config = TrainConfig {
            run: RunConfig::new("microwave"),
            agent: AgentConfig::for_method(Method::Cde),
            env: EnvConfig::default(),
        };
        if preset == Preset::Quick {
            let run = &mut config.run;
            run.num_train_frames = 600;
            run.num_seed_frames = 200;
            run.num_expl_steps = 200;
            run.eval_every_frames = 300;
            run.num_eval_episodes = 2;
            run.batch_size = 16;
            config.env.episode_steps = Some(100);
        }
        config
    }

    /// Builds the config from a preset, an optional TOML file and `key=value` overrides, then
    /// aligns the derived agent fields with the run and validates all three sections.
    pub fn resolve(preset: Preset, file: Option<&Path>, overrides: &[String]) -> Result<TrainConfig> {
        let mut table = toml::Table::try_from(TrainConfig::preset(preset)).context("serializing the preset")?;
        if let Some(path) = file {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
            let file_table: toml::Table = toml::from_str(&text).with_context(|| format!("parsing config {}", path.display()))?;
            merge(&mut table, file_table);
        }
        cde_core::apply_overrides(&mut table, overrides)?;
        TrainConfig::from_table(table)
    }

    /// Reads a run directory's resolved `config.toml` (for `--resume` and `eval`).
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let table: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        TrainConfig::from_table(table).with_context(|| format!("in {}", path.display()))
    }

    fn from_table(mut table: toml::Table) -> Result<TrainConfig> {
        for key in table.keys() {
            if !["run", "agent", "env"].contains(&key.as_str()) {
                bail!("config section `[{key}]` is unknown; the sections are [run], [agent] and [env]");
            }
        }
        let mut section = |name: &str| table.remove(name).unwrap_or_else(|| toml::Value::Table(toml::Table::new()));
        let run: RunConfig = section("run").try_into().map_err(|e| anyhow::anyhow!("[run]: {e}"))?;
        let agent: AgentConfig = section("agent").try_into().map_err(|e| anyhow::anyhow!("[agent]: {e}"))?;
        let env: EnvConfig = section("env").try_into().map_err(|e| anyhow::anyhow!("[env]: {e}"))?;
        let mut config = TrainConfig { run, agent, env };
        config.align()?;
        Ok(config)
    }

    /// The agent's sizes follow the run and the task (they are derived, not chosen), and the
    /// settings are checked, each error naming its field.
    fn align(&mut self) -> Result<()> {
        self.run.validate().context("[run]")?;
        let task = TaskSpec::get(&self.run.task)?;
        let agent = &mut self.agent;
        agent.image_size = self.run.image_size as usize;
        agent.frame_stack = self.run.frame_stack;
        agent.action_dim = task.action_dim;
        // The replay stores every concept's mask whatever the method; methods that read none ignore them.
        agent.num_concepts = task.concepts.len();
        agent.num_expl_steps = self.run.num_expl_steps;
        agent.validate().context("[agent]")?;
        if self.env.camera.width != self.run.image_size || self.env.camera.height != self.run.image_size {
            self.env.camera.width = self.run.image_size;
            self.env.camera.height = self.run.image_size;
        }
        Ok(())
    }

    /// The resolved config as TOML (every field written out).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).context("serializing the config")
    }
}

/// Deep-merges `overlay` into `base`: tables merge key by key, anything else is replaced.
fn merge(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(overlay_inner)) => merge(inner, overlay_inner),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_cde_on_microwave_with_ground_truth_masks_for_3e5_frames() {
        let config = TrainConfig::resolve(Preset::Paper, None, &[]).unwrap();
        assert_eq!(config.run.task, "microwave");
        assert_eq!(config.agent.method, Method::Cde);
        assert_eq!(config.run.mask_source.to_string(), "gt");
        assert_eq!(config.run.num_train_frames, 300_000);
        assert_eq!(config.agent.num_concepts, 1);
    }

    #[test]
    fn overrides_win_and_the_resolved_config_round_trips() {
        let overrides = ["run.task=knob".to_owned(), "agent.method=rgb".to_owned(), "run.batch_size=64".to_owned()];
        let config = TrainConfig::resolve(Preset::Quick, None, &overrides).unwrap();
        assert_eq!((config.run.task.as_str(), config.agent.method, config.run.batch_size), ("knob", Method::Rgb, 64));
        assert_eq!(config.agent.num_concepts, 1, "the knob task names one concept");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, config.to_toml().unwrap()).unwrap();
        assert_eq!(TrainConfig::load(&path).unwrap(), config);
    }

    #[test]
    fn bad_input_names_the_field() {
        let error = |overrides: &[&str]| {
            let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
            format!("{:#}", TrainConfig::resolve(Preset::Paper, None, &overrides).unwrap_err())
        };
        assert!(error(&["run.task=kettle"]).contains("valid tasks are: microwave, knob, switch, cabinet, lift"));
        assert!(error(&["agent.method=ppo"]).contains("method"));
        assert!(error(&["run.batch_size=0"]).contains("batch_size"));
        assert!(error(&["run.bogus=1"]).contains("bogus"));
        assert!(error(&["loop.steps=1"]).contains("[loop]"));
    }
}
