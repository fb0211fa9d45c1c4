//! The concrete [`MaskSource`]s: where the masks an agent learns from come from.
//!
//! CDE's claim is robustness to noisy masks, so the comparison needs several sources behind the
//! one trait:
//!
//! | spec | type | what the agent is given |
//! |---|---|---|
//! | `gt` | [`GroundTruthMasks`] | the renderer's exact masks |
//! | `noise:q`, `noise:accuracy=a` | [`SyntheticNoise`] | every pixel flipped with probability `q = 1 - a`, fresh per frame |
//! | `vlm`, `vlm:TASK` | [`VlmLike`] | a structured error model of Grounded-SAM2 (missed detections, wrong objects, boundary errors, tracking drift), with per-task presets |
//! | `external:COMMAND` | [`ExternalMaskSource`] | masks from a segmenter process (e.g. a real Grounded-SAM2) speaking a length-prefixed binary protocol over stdin/stdout |
//!
//! [`MaskSpec`] parses and prints those strings; [`mask_source_from_spec`] builds the source.
//! [`iou_report`] measures any source against ground truth on recorded episodes and
//! [`format_iou_table`] prints the result beside the paper's table ([`PAPER_VLM_IOU`]).
//! [`SyntheticEpisodes`] generates moving-blob episodes for this crate's tests (cde-core has no
//! envs); the shipped VLM-like presets are fitted on real env rollouts (`cargo xtask iou
//! --calibrate`, held out in cde-envs' `it::vlm_presets`).
//!
//! ```
//! use cde_core::{Mask, Image, MaskSource, TaskSpec, mask_source_from_spec};
//!
//! let task = TaskSpec::get("microwave")?;
//! let mut source = mask_source_from_spec("noise:accuracy=0.75", task, 7)?;
//! assert_eq!(source.describe(), "noise(q=0.250, accuracy=0.750)");
//! source.reset(0)?;
//! let rgb = Image::new(84, 84, 3);
//! let truth = vec![Mask::from_fn(84, 84, |x, y| x < 8 && y < 8)];
//! let given = source.masks(&rgb, &truth)?;
//! assert_eq!(given.len(), 1);
//! # Ok::<(), cde_core::Error>(())
//! ```

mod external;
mod gt;
mod iou;
mod noise;
mod synthetic;
mod vlm;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

pub use external::{ExternalConfig, ExternalMaskSource, PROTOCOL_VERSION, split_command_line};
pub use gt::GroundTruthMasks;
pub use iou::{
    ConceptIou, EpisodeIou, IouReport, LabelledFrame, PAPER_VISIBILITY_THRESHOLD_PX, PAPER_VLM_IOU, RecordedEpisode,
    format_iou_table, iou_report, iou_report_redrawn, paper_vlm_iou,
};
pub use noise::SyntheticNoise;
pub use synthetic::{PartShape, ScenePart, SyntheticEpisodes, SyntheticScene};
pub use vlm::{VlmCalibration, VlmErrorProfile, VlmLike, VlmPreset, calibrate_vlm_severity};

use crate::error::{Error, Result};
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;
use crate::task::TaskSpec;

/// The forms [`MaskSpec`] accepts, quoted in every parse error.
const VALID_FORMS: &str = "valid forms: `gt`; `noise:Q` or `noise:q=Q` (per-pixel flip probability Q in [0, 1]); \
     `noise:accuracy=A` (the paper's accuracy, Q = 1 - A); `vlm` (the task's VLM-like preset); \
     `vlm:TASK` (another task's preset); `external:COMMAND` (a segmenter process, see docs/external_masks.md)";

/// A mask source written as text, as on the command line and in run configs.
///
/// The grammar is a superset of the run config's `mask_source` field: `gt`, `noise:0.25`,
/// `noise:accuracy=0.75`, `vlm`, `vlm:knob`, `external:python3 scripts/grounded_sam2_sidecar.py`.
/// [`Display`](fmt::Display) prints the canonical form, which parses back to the same value.
#[derive(Clone, Debug, PartialEq)]
pub enum MaskSpec {
    /// The renderer's exact masks.
    GroundTruth,
    /// Ground truth XOR i.i.d. Bernoulli(`flip_probability`) pixel noise, drawn fresh per frame.
    Noise {
        /// Per-pixel flip probability q; the paper's "accuracy" a is `1 - q`.
        flip_probability: f64,
    },
    /// The VLM-like structured error model.
    Vlm {
        /// Whose preset to use: `None` for the run's own task, or a task id.
        preset: Option<String>,
    },
    /// An external segmenter process.
    External {
        /// The command line (program and arguments, split like a shell without expansions).
        command: String,
    },
}

impl MaskSpec {
    /// Builds the source for `task`, whose registered concepts name the masks (an external
    /// segmenter is told these names). `seed` is the run seed; each source derives its own stream.
    pub fn build(&self, task: &TaskSpec, seed: u64) -> Result<Box<dyn MaskSource>> {
        self.build_for_concepts(task, &task.concept_names(), seed)
    }

    /// Like [`MaskSpec::build`], with concept names from elsewhere (e.g. an LLM's answer).
    pub fn build_for_concepts(&self, task: &TaskSpec, concepts: &[String], seed: u64) -> Result<Box<dyn MaskSource>> {
        let seed = mask_source_seed(seed);
        Ok(match self {
            MaskSpec::GroundTruth => Box::new(GroundTruthMasks::new()),
            MaskSpec::Noise { flip_probability } => Box::new(SyntheticNoise::new(*flip_probability, seed)?),
            MaskSpec::Vlm { preset } => {
                let preset = VlmPreset::for_task(preset.as_deref().unwrap_or(task.id))?;
                Box::new(VlmLike::from_preset(&preset, seed))
            }
            MaskSpec::External { command } => {
                Box::new(ExternalMaskSource::new(ExternalConfig::from_command_line(command)?, concepts.to_vec()))
            }
        })
    }
}

impl FromStr for MaskSpec {
    type Err = Error;

    fn from_str(input: &str) -> Result<MaskSpec> {
        let invalid = |why: String| Error::MaskSource(format!("invalid mask spec `{input}`: {why}; {VALID_FORMS}"));
        let text = input.trim();
        let (kind, argument) = match text.split_once(':') {
            Some((kind, argument)) => (kind.trim(), Some(argument.trim())),
            None => (text, None),
        };
        match (kind, argument) {
            ("gt", None) => Ok(MaskSpec::GroundTruth),
            ("noise", Some(argument)) => {
                let (name, value) = match argument.split_once('=') {
                    Some((name, value)) => (name.trim(), value.trim()),
                    None => ("q", argument),
                };
                let number: f64 = value.parse().map_err(|_| invalid(format!("`{value}` is not a number")))?;
                if !(0.0..=1.0).contains(&number) {
                    return Err(invalid(format!("{name} = {number} is outside [0, 1]")));
                }
                match name {
                    "q" => Ok(MaskSpec::Noise { flip_probability: number }),
                    "accuracy" | "a" => Ok(MaskSpec::Noise { flip_probability: 1.0 - number }),
                    other => Err(invalid(format!("unknown noise parameter `{other}` (use `q` or `accuracy`)"))),
                }
            }
            ("vlm", None) => Ok(MaskSpec::Vlm { preset: None }),
            ("vlm", Some(task)) => {
                TaskSpec::get(task).map_err(|err| invalid(err.to_string()))?;
                Ok(MaskSpec::Vlm { preset: Some(task.to_owned()) })
            }
            ("external", Some(command)) if !command.is_empty() => {
                Ok(MaskSpec::External { command: command.to_owned() })
            }
            ("external", _) => Err(invalid("the command after `external:` is empty".to_owned())),
            ("gt", Some(_)) => Err(invalid("`gt` takes no argument".to_owned())),
            ("noise", None) => Err(invalid("`noise` needs a flip probability, e.g. `noise:0.25`".to_owned())),
            _ => Err(invalid(format!("unknown kind `{kind}`"))),
        }
    }
}

impl fmt::Display for MaskSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MaskSpec::GroundTruth => f.write_str("gt"),
            MaskSpec::Noise { flip_probability } => write!(f, "noise:{flip_probability}"),
            MaskSpec::Vlm { preset: None } => f.write_str("vlm"),
            MaskSpec::Vlm { preset: Some(task) } => write!(f, "vlm:{task}"),
            MaskSpec::External { command } => write!(f, "external:{command}"),
        }
    }
}

impl Serialize for MaskSpec {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for MaskSpec {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Parses `spec` (see [`MaskSpec`]) and builds the source for `task`'s registered concepts.
pub fn mask_source_from_spec(spec: &str, task: &TaskSpec, seed: u64) -> Result<Box<dyn MaskSource>> {
    spec.parse::<MaskSpec>()?.build(task, seed)
}

/// Separates the mask sources' random stream from the env's and the agent's, which derive theirs
/// from the same run seed.
const MASK_SOURCE_STREAM: u64 = 0x6d61_736b_5f73_7263; // "mask_src"

/// The seed a source built by [`MaskSpec::build`] from run seed `run_seed` is given (the run
/// seed mixed with the mask sources' own stream), so a source built by hand (e.g. by a
/// calibration) draws exactly the errors a run's source draws.
pub fn mask_source_seed(run_seed: u64) -> u64 {
    mix_seed(run_seed, MASK_SOURCE_STREAM)
}

/// SplitMix64 of two words: a well-spread seed for `ChaCha8Rng::seed_from_u64`.
pub(crate) fn mix_seed(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(17);
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Checks that every ground-truth mask has the frame's size (a renderer bug otherwise).
pub(crate) fn check_frame(rgb: &Image, ground_truth: &[Mask]) -> Result<()> {
    for mask in ground_truth {
        if (mask.width(), mask.height()) != (rgb.width(), rgb.height()) {
            return Err(Error::SizeMismatch {
                left_width: rgb.width(),
                left_height: rgb.height(),
                right_width: mask.width(),
                right_height: mask.height(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_print_canonically() {
        let cases = [
            ("gt", MaskSpec::GroundTruth, "gt"),
            (" noise:0.25 ", MaskSpec::Noise { flip_probability: 0.25 }, "noise:0.25"),
            ("noise:q=0.5", MaskSpec::Noise { flip_probability: 0.5 }, "noise:0.5"),
            ("noise:accuracy=0.75", MaskSpec::Noise { flip_probability: 0.25 }, "noise:0.25"),
            ("noise:a=1", MaskSpec::Noise { flip_probability: 0.0 }, "noise:0"),
            ("vlm", MaskSpec::Vlm { preset: None }, "vlm"),
            ("vlm:knob", MaskSpec::Vlm { preset: Some("knob".into()) }, "vlm:knob"),
            (
                "external:python3 side.py --x 'a b'",
                MaskSpec::External { command: "python3 side.py --x 'a b'".into() },
                "external:python3 side.py --x 'a b'",
            ),
        ];
        for (text, spec, canonical) in cases {
            let parsed: MaskSpec = text.parse().unwrap();
            assert_eq!(parsed, spec, "{text}");
            assert_eq!(parsed.to_string(), canonical);
            assert_eq!(canonical.parse::<MaskSpec>().unwrap(), spec);
        }
    }

    #[test]
    fn bad_specs_name_the_problem_and_the_valid_forms() {
        for (text, needle) in [
            ("noise", "needs a flip probability"),
            ("noise:1.5", "outside [0, 1]"),
            ("noise:abc", "not a number"),
            ("noise:sigma=0.1", "unknown noise parameter"),
            ("vlm:kettle", "unknown task `kettle`"),
            ("external:", "empty"),
            ("gt:1", "takes no argument"),
            ("sam", "unknown kind `sam`"),
        ] {
            let message = text.parse::<MaskSpec>().unwrap_err().to_string();
            assert!(message.contains(needle), "{text}: {message}");
            assert!(message.contains("valid forms"), "{text}: {message}");
        }
    }

    #[test]
    fn specs_round_trip_through_serde() {
        let spec = MaskSpec::Vlm { preset: Some("lift".into()) };
        let json = serde_json::to_string(&spec).unwrap();
        assert_eq!(json, "\"vlm:lift\"");
        assert_eq!(serde_json::from_str::<MaskSpec>(&json).unwrap(), spec);
        assert!(serde_json::from_str::<MaskSpec>("\"noise:2\"").is_err());
    }

    #[test]
    fn builds_every_kind_with_a_describing_name() {
        let task = TaskSpec::get("knob").unwrap();
        assert_eq!(mask_source_from_spec("gt", task, 1).unwrap().describe(), "gt");
        assert_eq!(mask_source_from_spec("noise:0.1", task, 1).unwrap().describe(), "noise(q=0.100, accuracy=0.900)");
        assert!(mask_source_from_spec("vlm", task, 1).unwrap().describe().starts_with("vlm(preset=knob"));
        assert!(mask_source_from_spec("vlm:lift", task, 1).unwrap().describe().starts_with("vlm(preset=lift"));
        let external = mask_source_from_spec("external:python3 sidecar.py", task, 1).unwrap();
        assert_eq!(external.describe(), "external(python3 sidecar.py)");
    }

    #[test]
    fn mixed_seeds_differ_per_input() {
        assert_ne!(mix_seed(1, 2), mix_seed(2, 1));
        assert_ne!(mix_seed(0, 0), mix_seed(0, 1));
    }
}
