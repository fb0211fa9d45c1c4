//! The run configuration: the loop-level settings of one training run, read from TOML with
//! `key=value` overrides from the command line.
//!
//! Keys keep DrQ-v2's `cfgs/config.yaml` names (`num_train_frames`, `nstep`,
//! `replay_buffer_size`, ...) so a config diffs against the reference. Frames are agent steps
//! times `action_repeat`, as in DrQ-v2's `train.py`; the derived step counts are methods, not
//! settable fields. Unknown keys, wrong types and out-of-range values are [`Error::Config`]
//! errors naming the field.
//!
//! ```
//! use cde_core::RunConfig;
//!
//! let config = RunConfig::from_toml_with_overrides("task = 'microwave'\nseed = 3", &["nstep=5", "device=wgpu"])?;
//! assert_eq!((config.seed, config.nstep), (3, 5));
//! assert_eq!(config.num_train_steps(), 300_000);
//!
//! let err = RunConfig::from_toml("task = 'microwave'\ndiscount = 1.5").unwrap_err();
//! assert!(err.to_string().contains("`discount`"));
//! # Ok::<(), cde_core::Error>(())
//! ```

use std::fmt;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mask_sources::MaskSpec;
use crate::replay::{RANDOM_SHIFT_PAD, ReplaySpec};
use crate::task::TaskSpec;

/// Which device runs the networks, by name: `flex` (CPU) or `wgpu` (GPU, or Mesa lavapipe).
///
/// Only names live here (cde-core links no backend); `cde_agents::burn_device` turns one into a
/// Burn device, with an error naming the cause when it cannot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// The CPU (Burn's `flex` backend): always available, deterministic for a seed.
    #[default]
    Flex,
    /// A GPU through wgpu (Vulkan, Metal, DX12, or lavapipe on a CPU machine); needs cde-agents'
    /// `wgpu` feature.
    Wgpu,
}

impl DeviceKind {
    /// Every device name, in the order of the docs.
    pub const ALL: [DeviceKind; 2] = [DeviceKind::Flex, DeviceKind::Wgpu];

    /// The name used in configs and on the command line (`flex`, `wgpu`).
    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Flex => "flex",
            DeviceKind::Wgpu => "wgpu",
        }
    }
}

impl fmt::Display for DeviceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DeviceKind {
    type Err = Error;

    /// Parses a config name; the error names the field `device` and both valid names.
    fn from_str(text: &str) -> Result<DeviceKind> {
        DeviceKind::ALL.into_iter().find(|kind| kind.name() == text).ok_or_else(|| {
            Error::config("device", format!("unknown device `{text}`; use `flex` (CPU) or `wgpu` (GPU, or lavapipe)"))
        })
    }
}

/// The settings of one training run. Every field has a default except `task`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Task id from the [`TaskSpec`] registry (`microwave`, `knob`, `switch`, `cabinet`, `lift`).
    pub task: String,
    /// Seed of everything random in the run (default 1: DrQ-v2 `seed`).
    #[serde(default = "defaults::seed")]
    pub seed: u64,
    /// Burn device, `flex` or `wgpu` (default `flex`: runs everywhere; assumption).
    #[serde(default = "defaults::device")]
    pub device: DeviceKind,
    /// Env frames to train for (default 3e5: the paper's run length, taken as frames with
    /// `action_repeat` 1; an assumption, the paper does not say frames or agent steps).
    #[serde(default = "defaults::num_train_frames", deserialize_with = "count")]
    pub num_train_frames: u64,
    /// Frames of uniform-random acting before updates start (default 2000 = DrQ-v2's 4000 frames at
    /// its `action_repeat` 2, i.e. 2000 agent steps).
    #[serde(default = "defaults::num_seed_frames", deserialize_with = "count")]
    pub num_seed_frames: u64,
    /// Agent steps whose actions are drawn uniformly from `[-1, 1]` (default 2000: DrQ-v2
    /// `num_expl_steps`).
    #[serde(default = "defaults::num_expl_steps", deserialize_with = "count")]
    pub num_expl_steps: u64,
    /// Frames between evaluations (default 10 000: DrQ-v2 `eval_every_frames`).
    #[serde(default = "defaults::eval_every_frames", deserialize_with = "count")]
    pub eval_every_frames: u64,
    /// Episodes per evaluation, deterministic policy (default 10: DrQ-v2); 0 disables evaluation.
    #[serde(default = "defaults::num_eval_episodes")]
    pub num_eval_episodes: u32,
    /// Which starts the evaluations draw (default `fresh`): `fresh` draws new episodes at every
    /// evaluation from an eval stream of the run seed, as DrQ-v2's eval env keeps its RNG stream,
    /// so no two evaluations and no two run seeds replay the same starts; `fixed` replays one
    /// common set (the same `num_eval_episodes` starts at every evaluation and for every run
    /// seed: runs before December 23, 2026 evaluated this way), for paired comparisons.
    #[serde(default)]
    pub eval_episodes_from: EvalEpisodes,
    /// Episodes of the final evaluation at the end of the run (default 50), drawn as
    /// `eval_episodes_from` says from a stream of their own; 0 ends the run with an ordinary
    /// evaluation of `num_eval_episodes` instead. Logged in eval.csv with `final` = 1.
    #[serde(default = "defaults::final_eval_episodes")]
    pub final_eval_episodes: u32,
    /// Frames per stacked observation (default 3: DrQ-v2 `frame_stack`).
    #[serde(default = "defaults::frame_stack")]
    pub frame_stack: usize,
    /// Env steps per agent step (default 1: the CDE tasks' `TaskSpec::action_repeat`; DrQ-v2 uses
    /// 2 on DMC). The loop applies each action this many times ([`crate::step_repeated`]: rewards
    /// summed, stopping at the episode's end) and stores one transition; frame counts are agent
    /// steps times this.
    #[serde(default = "defaults::action_repeat")]
    pub action_repeat: u32,
    /// Side of the square camera frame in pixels (default 84: DrQ-v2 and the paper).
    #[serde(default = "defaults::image_size")]
    pub image_size: u32,
    /// Replay capacity in transitions; the oldest whole episodes are evicted beyond it (default
    /// 1e6: DrQ-v2 `replay_buffer_size`; a 3e5-step run never evicts).
    #[serde(default = "defaults::replay_buffer_size", deserialize_with = "count")]
    pub replay_buffer_size: u64,
    /// Steps of the n-step return (default 3: DrQ-v2 `nstep`).
    #[serde(default = "defaults::nstep")]
    pub nstep: usize,
    /// Per-step discount gamma (default 0.99: DrQ-v2 `discount`).
    #[serde(default = "defaults::discount")]
    pub discount: f32,
    /// Transitions per update minibatch (default 256: DrQ-v2 `batch_size`).
    #[serde(default = "defaults::batch_size")]
    pub batch_size: usize,
    /// Where the agent's masks come from, a [`MaskSpec`]: `gt`, `noise:q`, `noise:accuracy=a`,
    /// `vlm`, `vlm:TASK` or `external:CMD` (default `gt`: the paper's VLM is replaced by the
    /// renderer's ids; an assumption, the paper's mask pipeline is not public).
    #[serde(default = "defaults::mask_source")]
    pub mask_source: MaskSpec,
    /// Frames between checkpoints (default 10 000, as `eval_every_frames`; an assumption: a
    /// checkpoint of the paper's CDE agent is ~115 MB). The loop checkpoints at the first episode
    /// end this many frames after the last checkpoint, and at every stop (the end of the run,
    /// Ctrl-C, `max_wall_s`); 0 checkpoints only at stops. Finished episodes are on disk either
    /// way (the replay writes each one), so a killed run loses at most this many frames of agent
    /// updates, never data.
    #[serde(default = "defaults::checkpoint_every_frames", deserialize_with = "count")]
    pub checkpoint_every_frames: u64,
    /// Write an agent snapshot at every evaluation (default false: DrQ-v2 `save_snapshot`).
    #[serde(default = "defaults::save_snapshot")]
    pub save_snapshot: bool,
    /// Wall-clock budget of one invocation of the loop in seconds (default 0: none). When it is
    /// spent, the run stops at the next episode boundary (so no collected step is lost), writes a
    /// checkpoint and exits; `--resume` continues it. It only says how long to run, so `--resume`
    /// may change it.
    #[serde(default)]
    pub max_wall_s: f64,
}

impl RunConfig {
    /// The fields that only say how long or where a run runs, not what it is: `--resume` may
    /// change these (recorded in the run's config.toml), and refuses every other field.
    pub const RESUMABLE_FIELDS: [&'static str; 4] = ["max_wall_s", "num_train_frames", "device", "checkpoint_every_frames"];
}

/// Where the evaluation episodes' starts come from (`run.eval_episodes_from`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalEpisodes {
    /// New starts at every evaluation, from an eval stream of the run seed.
    #[default]
    Fresh,
    /// One common set of starts for every evaluation and every run seed.
    Fixed,
}

/// The env seed of evaluation episodes: offset so they never coincide with training seeds.
const EVAL_SEED_OFFSET: u64 = 1 << 40;

impl EvalEpisodes {
    /// The env seed of episode `index` of the evaluation numbered `evaluation` (0, 1, ... in the
    /// order the run makes them; the final evaluation passes [`EvalEpisodes::FINAL`]) of the run
    /// seeded `run_seed`. `Fixed` ignores the run seed and the evaluation:
    /// `2^40 + index`, the set every run evaluated on before the fresh protocol.
    pub fn episode_seed(self, run_seed: u64, evaluation: u64, index: u64) -> u64 {
        match self {
            EvalEpisodes::Fixed => EVAL_SEED_OFFSET + index,
            // SplitMix64 of the three numbers: distinct streams per run seed and evaluation. The
            // top bit keeps every fresh seed apart from the fixed set, and from the training
            // episodes' seeds (`run_seed * 1_000_003 + episode`) for run seeds below 2^43.
            EvalEpisodes::Fresh => {
                let mixed = splitmix64(splitmix64(splitmix64(run_seed ^ 0xE7A1_5EED) ^ evaluation) ^ index);
                mixed | (1 << 63)
            }
        }
    }

    /// The evaluation number of the end-of-run evaluation (its starts differ from every periodic one).
    pub const FINAL: u64 = u64::MAX;

    /// The name used in configs (`fresh`, `fixed`).
    pub fn name(self) -> &'static str {
        match self {
            EvalEpisodes::Fresh => "fresh",
            EvalEpisodes::Fixed => "fixed",
        }
    }
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The defaults, one function per field so serde and [`RunConfig::new`] share them.
mod defaults {
    use super::{DeviceKind, MaskSpec};

    pub fn seed() -> u64 {
        1
    }
    pub fn device() -> DeviceKind {
        DeviceKind::Flex
    }
    pub fn num_train_frames() -> u64 {
        300_000
    }
    pub fn num_seed_frames() -> u64 {
        2_000
    }
    pub fn num_expl_steps() -> u64 {
        2_000
    }
    pub fn eval_every_frames() -> u64 {
        10_000
    }
    pub fn num_eval_episodes() -> u32 {
        10
    }
    pub fn final_eval_episodes() -> u32 {
        50
    }
    pub fn frame_stack() -> usize {
        3
    }
    pub fn action_repeat() -> u32 {
        1
    }
    pub fn image_size() -> u32 {
        84
    }
    pub fn replay_buffer_size() -> u64 {
        1_000_000
    }
    pub fn nstep() -> usize {
        3
    }
    pub fn discount() -> f32 {
        0.99
    }
    pub fn batch_size() -> usize {
        256
    }
    pub fn mask_source() -> MaskSpec {
        MaskSpec::GroundTruth
    }
    pub fn checkpoint_every_frames() -> u64 {
        10_000
    }
    pub fn save_snapshot() -> bool {
        false
    }
}

/// Counts may be written as integers or, as in DrQ-v2's YAML, in scientific notation (`3e5`).
fn count<'de, D: serde::Deserializer<'de>>(deserializer: D) -> std::result::Result<u64, D::Error> {
    struct CountVisitor;

    impl serde::de::Visitor<'_> for CountVisitor {
        type Value = u64;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a non-negative whole number such as 300000 or 3e5")
        }

        fn visit_u64<E: serde::de::Error>(self, value: u64) -> std::result::Result<u64, E> {
            Ok(value)
        }

        fn visit_i64<E: serde::de::Error>(self, value: i64) -> std::result::Result<u64, E> {
            u64::try_from(value).map_err(|_| E::custom(format!("{value} is negative")))
        }

        fn visit_f64<E: serde::de::Error>(self, value: f64) -> std::result::Result<u64, E> {
            // 2^53: above it not every whole number is representable as an f64.
            const MAX_EXACT: f64 = 9_007_199_254_740_992.0;
            if value.fract() == 0.0 && (0.0..=MAX_EXACT).contains(&value) {
                Ok(value as u64)
            } else {
                Err(E::custom(format!("{value} is not a non-negative whole number")))
            }
        }
    }

    deserializer.deserialize_any(CountVisitor)
}

impl RunConfig {
    /// The defaults for `task` (not validated: call [`RunConfig::validate`]).
    pub fn new(task: impl Into<String>) -> RunConfig {
        RunConfig {
            task: task.into(),
            seed: defaults::seed(),
            device: defaults::device(),
            num_train_frames: defaults::num_train_frames(),
            num_seed_frames: defaults::num_seed_frames(),
            num_expl_steps: defaults::num_expl_steps(),
            eval_every_frames: defaults::eval_every_frames(),
            num_eval_episodes: defaults::num_eval_episodes(),
            eval_episodes_from: EvalEpisodes::default(),
            final_eval_episodes: defaults::final_eval_episodes(),
            frame_stack: defaults::frame_stack(),
            action_repeat: defaults::action_repeat(),
            image_size: defaults::image_size(),
            replay_buffer_size: defaults::replay_buffer_size(),
            nstep: defaults::nstep(),
            discount: defaults::discount(),
            batch_size: defaults::batch_size(),
            mask_source: defaults::mask_source(),
            checkpoint_every_frames: defaults::checkpoint_every_frames(),
            save_snapshot: defaults::save_snapshot(),
            max_wall_s: 0.0,
        }
    }

    /// Parses TOML text and validates the result.
    pub fn from_toml(text: &str) -> Result<RunConfig> {
        RunConfig::from_toml_with_overrides(text, &[] as &[&str])
    }

    /// Parses TOML text, applies `key=value` overrides on top ([`apply_overrides`]), and
    /// validates the result.
    pub fn from_toml_with_overrides(text: &str, overrides: &[impl AsRef<str>]) -> Result<RunConfig> {
        let config: RunConfig = parse_toml_with_overrides(text, overrides)?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a TOML file, applies `key=value` overrides on top, and validates the result.
    pub fn load(path: impl AsRef<Path>, overrides: &[impl AsRef<str>]) -> Result<RunConfig> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        RunConfig::from_toml_with_overrides(&text, overrides)
    }

    /// The config as TOML, every field written out (the resolved config of a run directory).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("RunConfig should serialize to TOML")
    }

    /// Checks every field; the error names the first bad field and its valid range.
    pub fn validate(&self) -> Result<()> {
        if let Err(Error::UnknownTask { valid, .. }) = TaskSpec::get(&self.task) {
            return Err(Error::config("task", format!("unknown task `{}`; valid tasks are: {valid}", self.task)));
        }
        let range = |field: &str, value: u64, low: u64, high: u64| {
            if (low..=high).contains(&value) {
                Ok(())
            } else {
                Err(Error::config(field, format!("{value} is outside {low}..={high}")))
            }
        };
        const MAX_FRAMES: u64 = 1_000_000_000_000;
        range("num_train_frames", self.num_train_frames, 1, MAX_FRAMES)?;
        range("num_seed_frames", self.num_seed_frames, 0, self.num_train_frames)?;
        range("num_expl_steps", self.num_expl_steps, 0, MAX_FRAMES)?;
        range("eval_every_frames", self.eval_every_frames, 1, MAX_FRAMES)?;
        range("frame_stack", self.frame_stack as u64, 1, 16)?;
        range("action_repeat", self.action_repeat.into(), 1, 100)?;
        range("image_size", self.image_size.into(), 2 * RANDOM_SHIFT_PAD as u64 + 8, 1024)?;
        range("replay_buffer_size", self.replay_buffer_size, 1, MAX_FRAMES)?;
        range("nstep", self.nstep as u64, 1, 100)?;
        if !(self.max_wall_s.is_finite() && self.max_wall_s >= 0.0) {
            return Err(Error::config("max_wall_s", format!("{} must be a number of seconds >= 0 (0: no limit)", self.max_wall_s)));
        }
        range("batch_size", self.batch_size as u64, 1, 1 << 16)?;
        if !(self.discount > 0.0 && self.discount <= 1.0) {
            return Err(Error::config("discount", format!("{} is outside (0, 1]", self.discount)));
        }
        Ok(())
    }

    /// The task's registry entry.
    pub fn task_spec(&self) -> Result<&'static TaskSpec> {
        TaskSpec::get(&self.task)
    }

    /// Agent steps of training: `num_train_frames / action_repeat`.
    pub fn num_train_steps(&self) -> u64 {
        self.num_train_frames / u64::from(self.action_repeat)
    }

    /// Agent steps of random acting before updates: `num_seed_frames / action_repeat`.
    pub fn num_seed_steps(&self) -> u64 {
        self.num_seed_frames / u64::from(self.action_repeat)
    }

    /// Agent steps between evaluations: `eval_every_frames / action_repeat` (at least 1).
    pub fn eval_every_steps(&self) -> u64 {
        (self.eval_every_frames / u64::from(self.action_repeat)).max(1)
    }

    /// The replay buffer's spec for this run.
    pub fn replay_spec(&self, num_concepts: usize, action_dim: usize) -> ReplaySpec {
        ReplaySpec {
            height: self.image_size,
            width: self.image_size,
            num_concepts,
            action_dim,
            frame_stack: self.frame_stack,
            nstep: self.nstep,
            discount: self.discount,
            capacity_transitions: usize::try_from(self.replay_buffer_size).unwrap_or(usize::MAX),
        }
    }
}

/// Applies `key=value` overrides to a TOML table. Keys may be dotted (`agent.lr=1e-4`) to reach
/// into sub-tables, which are created when missing. Values are read as TOML (`nstep=5`,
/// `discount=0.95`, `save_snapshot=true`, `mask_source="noise:0.1"`); a value that is not valid
/// TOML is taken as a bare string (`task=microwave`, `mask_source=noise:0.1`).
pub fn apply_overrides(table: &mut toml::Table, overrides: &[impl AsRef<str>]) -> Result<()> {
    for text in overrides {
        let text = text.as_ref();
        let Some((key, value)) = text.split_once('=') else {
            return Err(Error::config(text, "an override must read key=value"));
        };
        let key = key.trim();
        let path: Vec<&str> = key.split('.').map(str::trim).collect();
        if path.iter().any(|part| part.is_empty()) {
            return Err(Error::config(key, format!("override `{text}` has an empty key")));
        }
        let value = parse_override_value(value.trim());
        let (last, parents) = path.split_last().expect("split never yields nothing");
        let mut current = &mut *table;
        for (depth, part) in parents.iter().enumerate() {
            let entry = current.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            current = match entry {
                toml::Value::Table(inner) => inner,
                _ => {
                    let field = path[..=depth].join(".");
                    return Err(Error::config(field, format!("is not a table, so `{key}` cannot be set")));
                }
            };
        }
        current.insert(last.to_string(), value);
    }
    Ok(())
}

fn parse_override_value(text: &str) -> toml::Value {
    match format!("value = {text}").parse::<toml::Table>() {
        Ok(mut table) => table.remove("value").expect("the key was just written"),
        Err(_) => toml::Value::String(text.to_owned()),
    }
}

/// Parses TOML text into any config type `T` after applying `key=value` overrides
/// ([`apply_overrides`]), so the front door can treat its own sections the same way.
/// Syntax errors, unknown fields, wrong types and bad values are [`Error::Config`] with the
/// dotted path of the offending field.
pub fn parse_toml_with_overrides<T: DeserializeOwned>(text: &str, overrides: &[impl AsRef<str>]) -> Result<T> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| Error::config(field_at(text, e.span()), e.message().to_owned()))?;
    apply_overrides(&mut table, overrides)?;
    // Re-serialise the merged table so errors carry a position, from which the field is found.
    let merged = toml::to_string(&table).expect("a TOML table should serialize");
    toml::from_str(&merged).map_err(|e| {
        let message = e.message();
        // A missing field has no line of its own: its name is in the message.
        let field = match message.strip_prefix("missing field `").and_then(|rest| rest.split_once('`')) {
            // The span of a missing field is its table: the whole text for the root table, the
            // `[section]` header line otherwise.
            Some((name, _)) => match e.span() {
                Some(span) if span.start > 0 => format!("{}.{name}", field_at(&merged, Some(span))),
                _ => name.to_owned(),
            },
            None => field_at(&merged, e.span()),
        };
        Error::config(field, message.to_owned())
    })
}

/// The dotted path of the key on the line that `span` points into (`[section]` headers above it
/// give the prefix); `<config>` when there is no position.
fn field_at(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    let Some(span) = span else { return "<config>".to_owned() };
    let start = span.start.min(text.len());
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line = text[line_start..line_end].trim();
    let section = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_owned());
    let unquote = |s: &str| s.trim().trim_matches('"').trim_matches('\'').to_owned();
    let key = match line.split_once('=') {
        Some((key, _)) => unquote(key),
        None if line.starts_with('[') => return unquote(line.trim_matches(|c| c == '[' || c == ']')),
        None => return section.unwrap_or_else(|| "<config>".to_owned()),
    };
    match section {
        Some(section) if !section.is_empty() => format!("{section}.{key}"),
        _ => key,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    /// `fresh` never gives the same start twice: not between evaluations, not between run seeds,
    /// not against the final evaluation or the `fixed` set; `fixed` is the set every run
    /// evaluated on before (2^40 + index), whatever the seed and evaluation.
    #[test]
    fn fresh_eval_episodes_differ_between_evaluations_and_run_seeds() {
        let mut seen = HashSet::new();
        for run_seed in 0..4 {
            for evaluation in (0..30).chain([EvalEpisodes::FINAL]) {
                for index in 0..50 {
                    let seed = EvalEpisodes::Fresh.episode_seed(run_seed, evaluation, index);
                    assert!(seen.insert(seed), "seed {seed} drawn twice (run {run_seed}, evaluation {evaluation}, episode {index})");
                    assert!(seed >= 1 << 63, "fresh seeds stay apart from the fixed set and the training seeds");
                }
            }
        }
        for (run_seed, evaluation) in [(0, 0), (1, 0), (0, 7), (5, EvalEpisodes::FINAL)] {
            let fixed: Vec<u64> = (0..10).map(|i| EvalEpisodes::Fixed.episode_seed(run_seed, evaluation, i)).collect();
            assert_eq!(fixed, (0..10).map(|i| (1u64 << 40) + i).collect::<Vec<_>>());
        }
        // The same arguments, the same start: a resumed run draws what it would have.
        assert_eq!(EvalEpisodes::Fresh.episode_seed(3, 2, 1), EvalEpisodes::Fresh.episode_seed(3, 2, 1));
    }

    #[test]
    fn eval_protocol_fields_parse_and_default() {
        let config = RunConfig::from_toml("task = \"microwave\"").unwrap();
        assert_eq!((config.eval_episodes_from, config.final_eval_episodes), (EvalEpisodes::Fresh, 50));
        let config = RunConfig::from_toml("task = \"microwave\"\neval_episodes_from = \"fixed\"\nfinal_eval_episodes = 0").unwrap();
        assert_eq!((config.eval_episodes_from, config.final_eval_episodes), (EvalEpisodes::Fixed, 0));
        let err = RunConfig::from_toml("task = \"microwave\"\neval_episodes_from = \"random\"").unwrap_err().to_string();
        assert!(err.contains("fresh") && err.contains("fixed"), "{err}");
    }

    fn field_of(err: Error) -> String {
        match err {
            Error::Config { field, .. } => field,
            other => panic!("expected a config error, got {other}"),
        }
    }

    #[test]
    fn defaults_are_the_documented_values() {
        let config = RunConfig::from_toml("task = 'lift'").unwrap();
        assert_eq!(config, RunConfig::new("lift"));
        assert_eq!(config.num_train_frames, 300_000);
        assert_eq!(config.num_seed_frames, 2_000);
        assert_eq!(config.eval_every_frames, 10_000);
        assert_eq!(config.checkpoint_every_frames, 10_000);
        assert_eq!(config.num_eval_episodes, 10);
        assert_eq!((config.frame_stack, config.action_repeat, config.image_size), (3, 1, 84));
        assert_eq!((config.nstep, config.discount, config.batch_size), (3, 0.99, 256));
        assert_eq!(config.device, DeviceKind::Flex);
    }

    #[test]
    fn resolved_config_round_trips_through_toml() {
        let mut config = RunConfig::new("knob");
        config.mask_source = MaskSpec::External { command: "python seg.py --fast".into() };
        config.device = DeviceKind::Wgpu;
        let text = config.to_toml_string();
        assert_eq!(RunConfig::from_toml(&text).unwrap(), config);
    }

    #[test]
    fn device_names_parse_and_print() {
        for kind in DeviceKind::ALL {
            assert_eq!(kind.name().parse::<DeviceKind>().unwrap(), kind);
            assert_eq!(kind.to_string(), kind.name());
        }
        let err = "cuda".parse::<DeviceKind>().unwrap_err();
        let message = err.to_string();
        assert!(message.contains("`flex`") && message.contains("`wgpu`"), "{message}");
        assert_eq!(field_of(err), "device");
    }

    #[test]
    fn counts_accept_scientific_notation() {
        let config = RunConfig::from_toml_with_overrides("task = 'knob'\nnum_train_frames = 1.1e6", &["replay_buffer_size=1e5"]).unwrap();
        assert_eq!(config.num_train_frames, 1_100_000);
        assert_eq!(config.replay_buffer_size, 100_000);
        let err = RunConfig::from_toml("task = 'knob'\nnum_train_frames = 2.5").unwrap_err();
        assert_eq!(field_of(err), "num_train_frames");
    }

    #[test]
    fn derived_step_counts_divide_by_action_repeat() {
        let config = RunConfig::from_toml_with_overrides("task = 'switch'", &["action_repeat=2", "num_seed_frames=4000"]).unwrap();
        assert_eq!(config.num_train_steps(), 150_000);
        assert_eq!(config.num_seed_steps(), 2_000);
        assert_eq!(config.eval_every_steps(), 5_000);
        let spec = config.replay_spec(1, 4);
        assert_eq!((spec.height, spec.width, spec.nstep, spec.capacity_transitions), (84, 84, 3, 1_000_000));
    }

    #[test]
    fn mask_source_takes_every_mask_spec_form() {
        for (text, spec) in [
            ("gt", MaskSpec::GroundTruth),
            ("noise:0.25", MaskSpec::Noise { flip_probability: 0.25 }),
            ("noise:accuracy=0.75", MaskSpec::Noise { flip_probability: 0.25 }),
            ("vlm:knob", MaskSpec::Vlm { preset: Some("knob".into()) }),
            ("external:python seg.py", MaskSpec::External { command: "python seg.py".into() }),
        ] {
            let config = RunConfig::from_toml(&format!("task = 'lift'\nmask_source = '{text}'")).unwrap();
            assert_eq!(config.mask_source, spec, "{text}");
            assert_eq!(RunConfig::from_toml(&config.to_toml_string()).unwrap(), config);
        }
    }

    #[test]
    fn errors_name_the_field() {
        for (text, overrides, field, needle) in [
            ("task = 'microwave'\nnstepp = 3", vec![], "nstepp", "unknown field"),
            ("task = 'microwave'", vec!["bogus=1"], "bogus", "unknown field"),
            ("task = 'microwave'\nnstep = 'three'", vec![], "nstep", "invalid type"),
            ("task = 'microwave'", vec!["device=cuda"], "device", "unknown variant"),
            ("task = 'microwave'", vec!["mask_source=noise:2"], "mask_source", "outside [0, 1]"),
            // The gate's settings are the agent's (`agent.cde.eps`, `agent.cde.gate_source_train`).
            ("task = 'microwave'", vec!["gate_source=clean"], "gate_source", "unknown field"),
            ("task = 'microwave'", vec!["gate_threshold_px=20"], "gate_threshold_px", "unknown field"),
            ("task = 'oven'", vec![], "task", "valid tasks are: microwave"),
            ("task = 'microwave'", vec!["discount=1.5"], "discount", "outside (0, 1]"),
            ("task = 'microwave'", vec!["nstep=0"], "nstep", "outside 1..=100"),
            ("task = 'microwave'", vec!["frame_stack=0"], "frame_stack", "outside 1..=16"),
            ("task = 'microwave'", vec!["batch_size=0"], "batch_size", "outside"),
            ("task = 'microwave'", vec!["num_seed_frames=400000"], "num_seed_frames", "outside 0..=300000"),
            ("task = 'microwave'", vec!["image_size=8"], "image_size", "outside"),
            ("seed = 1", vec![], "task", "missing field `task`"),
            ("task = 'microwave'\nseed = ", vec![], "seed", ""),
            ("task = 'microwave'", vec!["seed"], "seed", "key=value"),
            ("task = 'microwave'\nseed = 2", vec!["seed.x=1"], "seed", "not a table"),
            ("task = 'microwave'", vec!["seed.x=1"], "seed", "invalid type"),
        ] {
            let err = RunConfig::from_toml_with_overrides(text, &overrides).unwrap_err();
            let message = err.to_string();
            assert!(message.contains(needle), "{text:?} {overrides:?}: {message}");
            assert_eq!(field_of(err), field, "{text:?} {overrides:?}: {message}");
        }
    }

    #[test]
    fn overrides_reach_nested_tables() {
        #[derive(Deserialize, Debug, PartialEq)]
        #[serde(deny_unknown_fields)]
        struct Outer {
            run: Inner,
            name: String,
        }
        #[derive(Deserialize, Debug, PartialEq)]
        #[serde(deny_unknown_fields)]
        struct Inner {
            lr: f64,
            layers: u32,
        }
        let text = "name = 'a'\n[run]\nlr = 0.1\nlayers = 2\n";
        let outer: Outer = parse_toml_with_overrides(text, &["run.lr=1e-4", "name=b c"]).unwrap();
        assert_eq!(outer, Outer { run: Inner { lr: 1e-4, layers: 2 }, name: "b c".into() });
        let err = parse_toml_with_overrides::<Outer>(text, &["run.layers=two"]).unwrap_err();
        assert_eq!(field_of(err), "run.layers");
        let err = parse_toml_with_overrides::<Outer>(text, &["run.depth=3"]).unwrap_err();
        assert_eq!(field_of(err), "run.depth");
        let err = parse_toml_with_overrides::<Outer>("name = 'a'\n[run]\nlr = 0.1\n", &[] as &[&str]).unwrap_err();
        assert_eq!(field_of(err), "run.layers");
        let err = parse_toml_with_overrides::<Outer>("[run]\nlr = 0.1\nlayers = 1\n", &[] as &[&str]).unwrap_err();
        assert_eq!(field_of(err), "name");
    }
}
