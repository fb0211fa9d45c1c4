//! The whole configuration of a training run, as one TOML file with three sections:
//! `[run]` (the loop: task, steps, masks, replay; `cde_core::RunConfig`), `[agent]` (the learner:
//! method and every DrQ-v2 / CDE / DRND knob; `cde_agents::AgentConfig`) and `[env]` (physics,
//! control and camera; `cde_envs::EnvConfig`).
//!
//! Layers, later ones winning: a preset (`paper`, the default, or `quick`), then `--config FILE`,
//! then the named flags (`--task`, `--method`, ...), then `key=value` overrides
//! (`agent.lr=3e-4`, `run.mask_source=noise:0.1`, `env.terminate_on_success=true`).

use std::path::Path;

use anyhow::{Context, Result};
use cde_agents::{AgentConfig, Method};
use cde_core::{RunConfig, TaskSpec};
use cde_envs::{EnvConfig, FingerVisual, RenderQuality};
use serde::{Deserialize, Serialize};

/// Everything a run needs; written to `RUN_DIR/config.toml` before the first step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Names of the exploration methods a program of its own added to the agent through
    /// [`crate::Trainer::method`], after the ones `agent.method` builds (empty for `xtask train`).
    /// Written by the trainer, checked on resume; plots and reports label the run
    /// `METHOD+NAME` ([`TrainConfig::method_label`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub user_methods: Vec<String>,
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
            user_methods: Vec::new(),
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
            run.final_eval_episodes = 2;
            run.batch_size = 16;
            config.env.episode_steps = Some(100);
        }
        config
    }

    /// Builds the config from a preset, an optional TOML file and `key=value` overrides, then
    /// aligns the derived agent fields with the run and validates all three sections. An error
    /// names the field (`run.nstep`) and where its value was set: `FILE:LINE:COLUMN` in the file,
    /// or the override.
    pub fn resolve(preset: Preset, file: Option<&Path>, overrides: &[String]) -> Result<TrainConfig> {
        let mut table = toml::Table::try_from(TrainConfig::preset(preset)).context("serializing the preset")?;
        let mut text = None;
        if let Some(path) = file {
            let file_text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
            // toml's own message gives the line and column of a syntax error.
            let file_table: toml::Table =
                toml::from_str(&file_text).with_context(|| format!("parsing config {}", path.display()))?;
            merge(&mut table, file_table);
            text = Some(file_text);
        }
        let origins = Origins { file: file.zip(text.as_deref()), whole_file: false, overrides };
        let merged = toml::to_string(&table).context("serializing the merged config")?;
        let mut config: TrainConfig =
            cde_core::parse_toml_with_overrides(&merged, overrides).map_err(|e| origins.core_error(e))?;
        config.align(&origins)?;
        Ok(config)
    }

    /// Reads a run directory's resolved `config.toml` (for `--resume` and `eval`).
    pub fn load(path: &Path) -> Result<TrainConfig> {
        TrainConfig::load_for_resume(path, &[])
    }

    /// [`TrainConfig::load`] with `key=value` overrides of the fields that only say how long or
    /// where the run runs (`run.max_wall_s`, `run.num_train_frames`, `run.device`,
    /// `run.checkpoint_every_frames`:
    /// [`RunConfig::RESUMABLE_FIELDS`]); any other key is refused, since it would change the
    /// experiment half-way.
    pub fn load_for_resume(path: &Path, overrides: &[String]) -> Result<TrainConfig> {
        for item in overrides {
            let key = item.split_once('=').map_or(item.as_str(), |(key, _)| key).trim();
            let resumable = key.strip_prefix("run.").is_some_and(|field| RunConfig::RESUMABLE_FIELDS.contains(&field));
            anyhow::ensure!(
                resumable,
                "--resume continues {} as it was configured: `{key}` would change the experiment. Only how long \
                 or where it runs may change: {} (flags --frames, --device)",
                path.display(),
                RunConfig::RESUMABLE_FIELDS.map(|f| format!("run.{f}")).join(", ")
            );
        }
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let table = toml::from_str::<toml::Table>(&text).with_context(|| format!("parsing {}", path.display()))?;
        let origins = Origins { file: Some((path, &text)), whole_file: true, overrides };
        let mut config: TrainConfig =
            cde_core::parse_toml_with_overrides(&text, overrides).map_err(|e| origins.core_error(e))?;
        // A run's config.toml holds every field. One without `env.camera.render_quality` was
        // written before the textured look (the field came with it), so the run was trained in
        // the flat look and continues in it.
        let camera = table.get("env").and_then(|env| env.get("camera"));
        if camera.is_none_or(|camera| camera.get("render_quality").is_none()) {
            config.env.camera.render_quality = RenderQuality::Flat;
            eprintln!(
                "{} predates env.camera.render_quality: continuing in the flat look it was trained in",
                path.display()
            );
        }
        // Likewise a run without `env.finger_visual` predates the kitchen's reference fingers: it
        // drew the collision pads in every task.
        if table.get("env").is_none_or(|env| env.get("finger_visual").is_none()) {
            config.env.finger_visual = Some(FingerVisual::Pad);
            eprintln!(
                "{} predates env.finger_visual: continuing with the finger pads it was trained with",
                path.display()
            );
        }
        config.align(&origins)?;
        Ok(config)
    }

    /// The agent's sizes follow the run and the task (they are derived, not chosen), and the
    /// settings are checked, each error naming its field.
    fn align(&mut self, origins: &Origins<'_>) -> Result<()> {
        self.run.validate().map_err(|e| origins.section_error("run", e))?;
        let task = TaskSpec::get(&self.run.task)?;
        let agent = &mut self.agent;
        agent.image_size = self.run.image_size as usize;
        agent.frame_stack = self.run.frame_stack;
        agent.action_dim = task.action_dim;
        // The replay stores every concept's mask whatever the method; methods that read none ignore them.
        agent.num_concepts = task.concepts.len();
        agent.num_expl_steps = self.run.num_expl_steps;
        agent.validate().map_err(|e| match e {
            cde_agents::Error::InvalidConfig { field, reason } => origins.error(&format!("agent.{field}"), reason),
            other => anyhow::Error::new(other).context("[agent]"),
        })?;
        self.env.camera.width = self.run.image_size;
        self.env.camera.height = self.run.image_size;
        // Written out, so that the run keeps its fingers' look if the task's default changes.
        let fingers = cde_envs::finger_visual_of(&self.run.task, &self.env).map_err(|e| origins.error("env.finger_visual", e.to_string()))?;
        self.env.finger_visual = Some(fingers);
        Ok(())
    }

    /// The method as plots, reports and run directory names show it: `agent.method`, then each of
    /// [`TrainConfig::user_methods`] after a `+` (`rgb+rnd`).
    pub fn method_label(&self) -> String {
        method_label(&self.agent.method.to_string(), &self.user_methods)
    }

    /// The resolved config as TOML (every field written out).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).context("serializing the config")
    }
}

/// Deep-merges `overlay` into `base`: tables merge key by key, anything else is replaced.
/// `METHOD+USER+...`: the label of a run of `method` with user methods added (see
/// [`TrainConfig::method_label`]); shared with the plots, which read config.toml as a table.
pub fn method_label(method: &str, user_methods: &[String]) -> String {
    std::iter::once(method).chain(user_methods.iter().map(String::as_str)).collect::<Vec<_>>().join("+")
}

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

/// Fields of older configs that moved, with where they live now.
const MOVED_FIELDS: [(&str, &str); 2] = [
    ("run.gate_threshold_px", "the gate's threshold is `agent.cde.eps` (pixels, default 20)"),
    ("run.gate_source", "the gate's source is `agent.cde.gate_source_train` (`given`, `clean` or `predicted`)"),
];

/// Where the values of a config came from, so an error can say where to fix it.
struct Origins<'a> {
    /// The TOML file and its text, if one was read.
    file: Option<(&'a Path, &'a str)>,
    /// Whether the file holds every value (a resolved `config.toml`) rather than a layer over the
    /// preset.
    whole_file: bool,
    /// The `key=value` overrides, applied last.
    overrides: &'a [String],
}

impl Origins<'_> {
    /// An error about the dotted `field` (`run.nstep`), led by `FILE:LINE:COLUMN` of the key when
    /// the file set it, or naming the override that set it.
    fn error(&self, field: &str, message: impl std::fmt::Display) -> anyhow::Error {
        let set_by = self.overrides.iter().rev().find(|text| {
            let key = text.split_once('=').map_or(text.as_str(), |(key, _)| key).trim();
            key == field || field.starts_with(&format!("{key}.")) || key.starts_with(&format!("{field}."))
        });
        if let Some(text) = set_by {
            return anyhow::anyhow!("config field `{field}` (set by `{text}`): {message}");
        }
        match self.file {
            Some((path, text)) => match locate(text, field) {
                Some((line, column)) => {
                    anyhow::anyhow!("{}:{line}:{column}: config field `{field}`: {message}", path.display())
                }
                None if self.whole_file => anyhow::anyhow!("{}: config field `{field}`: {message}", path.display()),
                None => anyhow::anyhow!("config field `{field}`: {message}"),
            },
            None => anyhow::anyhow!("config field `{field}`: {message}"),
        }
    }

    /// A `cde_core` config error whose field is relative to `section`.
    fn section_error(&self, section: &str, error: cde_core::Error) -> anyhow::Error {
        match error {
            cde_core::Error::Config { field, message } => self.error(&format!("{section}.{field}"), message),
            other => anyhow::Error::new(other).context(format!("[{section}]")),
        }
    }

    /// A `cde_core::parse_toml_with_overrides` error on the whole config (fields `run.nstep`, ...).
    fn core_error(&self, error: cde_core::Error) -> anyhow::Error {
        let cde_core::Error::Config { field, message } = error else {
            return anyhow::Error::new(error);
        };
        if !field.contains('.') && message.starts_with("unknown field") {
            let error = anyhow::anyhow!("config section `[{field}]` is unknown; the sections are [run], [agent] and [env]");
            return match self.file.and_then(|(path, text)| Some((path, locate(text, &field)?))) {
                Some((path, (line, column))) => error.context(format!("{}:{line}:{column}", path.display())),
                None => error,
            };
        }
        if let Some((_, moved)) = MOVED_FIELDS.iter().find(|(old, _)| *old == field) {
            return self.error(&field, format!("no longer exists: {moved}"));
        }
        self.error(&field, message)
    }
}

/// Line and column (both from 1) of the key at dotted `field` in TOML `text`, if the text sets it.
fn locate(text: &str, field: &str) -> Option<(usize, usize)> {
    let document = toml::de::DeTable::parse(text).ok()?;
    let mut table = document.get_ref();
    let mut parts = field.split('.').peekable();
    while let Some(part) = parts.next() {
        let (key, value) = table.iter().find(|(key, _)| {
            let key: &str = key.get_ref();
            key == part
        })?;
        if parts.peek().is_none() {
            let start = key.span().start.min(text.len());
            let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
            return Some((text[..start].matches('\n').count() + 1, text[line_start..start].chars().count() + 1));
        }
        match value.get_ref() {
            toml::de::DeValue::Table(inner) => table = inner,
            _ => return None,
        }
    }
    None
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
    fn a_run_from_before_the_textured_look_continues_flat() {
        let config = TrainConfig::resolve(Preset::Quick, None, &[]).unwrap();
        assert_eq!(config.env.camera.render_quality, RenderQuality::Textured, "the default look");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        let text = config.to_toml().unwrap();
        let old: String = text.lines().filter(|line| !line.starts_with("render_quality")).map(|line| format!("{line}\n")).collect();
        assert_ne!(old, text, "the dump names the look");
        std::fs::write(&path, old).unwrap();
        assert_eq!(TrainConfig::load(&path).unwrap().env.camera.render_quality, RenderQuality::Flat);
        std::fs::write(&path, text).unwrap();
        assert_eq!(TrainConfig::load(&path).unwrap(), config, "a run that names its look keeps it");
    }

    #[test]
    fn a_run_names_its_fingers_and_one_from_before_them_keeps_the_pads() {
        let kitchen = TrainConfig::resolve(Preset::Quick, None, &[]).unwrap();
        assert_eq!(kitchen.env.finger_visual, Some(FingerVisual::KITCHEN), "{}", kitchen.run.task);
        let lift = TrainConfig::resolve(Preset::Quick, None, &["run.task=lift".to_string()]).unwrap();
        assert_eq!(lift.env.finger_visual, Some(FingerVisual::Pad));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        let text = kitchen.to_toml().unwrap();
        assert!(text.contains("finger_visual"), "the dump names the fingers:\n{text}");
        std::fs::write(&path, &text).unwrap();
        assert_eq!(TrainConfig::load(&path).unwrap(), kitchen, "a run that names its fingers keeps them");
        let mut table: toml::Table = toml::from_str(&text).unwrap();
        table["env"].as_table_mut().unwrap().remove("finger_visual").expect("the dump has env.finger_visual");
        let old = toml::to_string(&table).unwrap();
        assert!(!old.contains("finger_visual"), "{old}");
        std::fs::write(&path, old).unwrap();
        assert_eq!(TrainConfig::load(&path).unwrap().env.finger_visual, Some(FingerVisual::Pad));
    }

    #[test]
    fn bad_input_names_the_field() {
        let error = |overrides: &[&str]| {
            let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
            format!("{:#}", TrainConfig::resolve(Preset::Paper, None, &overrides).unwrap_err())
        };
        assert!(error(&["run.task=kettle"]).contains("valid tasks are: microwave, knob, switch, cabinet, lift"));
        assert!(error(&["agent.method=ppo"]).contains("`agent.method` (set by `agent.method=ppo`)"));
        assert!(error(&["run.batch_size=0"]).contains("`run.batch_size`"));
        assert!(error(&["run.bogus=1"]).contains("bogus"));
        assert!(error(&["loop.steps=1"]).contains("[loop]"));
        assert!(error(&["agent.cde.eps=9999"]).contains("`agent.cde.eps` (set by `agent.cde.eps=9999`): is 9999 pixels"));
        let message = error(&["agent.cde.gate_source_train=noisy"]);
        assert!(message.contains("`agent.cde.gate_source_train`") && message.contains("`given`, `clean`, `predicted`"), "{message}");
    }

    #[test]
    fn the_gate_is_set_in_one_place() {
        let overrides = ["agent.cde.gate_source_train=clean".to_owned(), "agent.cde.eps=30".to_owned()];
        let config = TrainConfig::resolve(Preset::Quick, None, &overrides).unwrap();
        assert_eq!((config.agent.cde.gate_source_train, config.agent.cde.eps), (cde_agents::GateSource::Clean, 30));
        for (old, new) in [("run.gate_source=clean", "agent.cde.gate_source_train"), ("run.gate_threshold_px=20", "agent.cde.eps")] {
            let message = format!("{:#}", TrainConfig::resolve(Preset::Quick, None, &[old.to_owned()]).unwrap_err());
            assert!(message.contains(&format!("`{}`", old.split('=').next().unwrap())) && message.contains(new), "{message}");
        }
    }

    #[test]
    fn a_bad_config_file_names_the_line_column_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("my.toml");
        let error = |text: &str, overrides: &[&str]| {
            std::fs::write(&path, text).unwrap();
            let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
            format!("{:#}", TrainConfig::resolve(Preset::Quick, Some(&path), &overrides).unwrap_err())
        };
        let at = |line: usize, column: usize| format!("{}:{line}:{column}: config field", path.display());

        let message = error("[run]\nseed = 3\nnstep = 'three'\n", &[]);
        assert!(message.contains(&format!("{} `run.nstep`", at(3, 1))) && message.contains("invalid type"), "{message}");
        let message = error("[agent]\nmethod = 'cde'\n[agent.cde]\n  gate_source_train = 'noisy'\n", &[]);
        assert!(message.contains(&format!("{} `agent.cde.gate_source_train`", at(4, 3))), "{message}");
        assert!(message.contains("`given`, `clean`, `predicted`"), "{message}");
        let message = error("[run]\nbatch_size = 0\n", &[]);
        assert!(message.contains(&format!("{} `run.batch_size`: 0 is outside", at(2, 1))), "{message}");
        let message = error("[agent]\ncde.eps = 9999\n", &[]);
        assert!(message.contains(&format!("{} `agent.cde.eps`", at(2, 5))), "{message}");
        let message = error("[run]\ngate_source = 'clean'\n", &[]);
        assert!(message.contains(&format!("{} `run.gate_source`", at(2, 1))) && message.contains("agent.cde.gate_source_train"), "{message}");
        let message = error("[loop]\nsteps = 1\n", &[]);
        assert!(message.contains(&format!("{}:1:2", path.display())) && message.contains("[loop]"), "{message}");
        // A syntax error: toml's own message, with its position.
        let message = error("[run]\nseed = \n", &[]);
        assert!(message.contains("my.toml") && message.contains("line 2"), "{message}");
        // An override wins over the file, and the error says so.
        let message = error("[run]\nnstep = 3\n", &["run.nstep=0"]);
        assert!(message.contains("`run.nstep` (set by `run.nstep=0`)"), "{message}");
    }

    #[test]
    fn a_resolved_config_file_is_checked_with_positions() {
        let config = TrainConfig::resolve(Preset::Quick, None, &[]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        let text = config.to_toml().unwrap().replace("nstep = 3", "nstep = 0");
        std::fs::write(&path, &text).unwrap();
        let line = text.lines().position(|l| l.starts_with("nstep")).unwrap() + 1;
        let message = format!("{:#}", TrainConfig::load(&path).unwrap_err());
        assert!(message.contains(&format!("{}:{line}:1: config field `run.nstep`", path.display())), "{message}");
    }
}
