//! The vocabulary of CDE-rs: what every other crate speaks.
//!
//! `cde-core` owns the [`Env`] / [`VecEnv`] traits (Gymnasium semantics: `terminated` vs
//! `truncated`), the [`Observation`] an env returns, the u8 [`Image`] and bit-packed [`Mask`] types,
//! the [`TaskSpec`] registry of the five CDE tasks, the [`MaskSource`] contract through which an
//! agent is given (possibly noisy) concept masks, frame stacking, DrQ-v2 schedules, the u8 replay
//! buffer with n-step sampling and crash-safe episode files, and the run configuration.
//!
//! It never links Burn, Rapier or wgpu: a researcher can plug in a new env (or a new mask source)
//! by depending on this crate alone. A new exploration method needs `cde-agents` too, whose
//! `Exploration` trait it implements on the agent's tensors.
//!
//! ```
//! use cde_core::{Action, Mask, TaskSpec};
//!
//! let task = TaskSpec::get("microwave")?;
//! assert_eq!(task.concepts, ["microwave door handle"]);
//!
//! // Actions are checked before they reach the physics.
//! assert!(Action::new(vec![0.0, f32::NAN, 0.0, 0.0]).validate(task.action_dim).is_err());
//!
//! // Masks are bit-packed; the visibility gate counts their pixels.
//! let mask = Mask::from_fn(84, 84, |x, y| x < 10 && y < 5);
//! assert_eq!(mask.count(), 50);
//! # Ok::<(), cde_core::Error>(())
//! ```
#![deny(missing_docs)]

mod action;
mod env;
mod error;
mod image;
mod mask;
mod mask_source;
mod task;

pub use action::Action;
pub use env::{Env, Observation, Step, StepInfo, VecEnv, step_repeated};
pub use error::{Error, Result};
pub use image::Image;
pub use mask::Mask;
pub use mask_source::MaskSource;
pub use task::TaskSpec;

mod config;
mod frame_stack;
mod fsutil;
mod replay;
mod schedule;

pub use config::{DeviceKind, EvalEpisodes, RunConfig, apply_overrides, parse_toml_with_overrides};
pub use frame_stack::{DEFAULT_FRAME_STACK, FrameStack, hwc_to_chw, stack_frame_indices};
pub use fsutil::{sync_dir, write_atomic, write_atomic_with};
pub use replay::{
    Batch, EpisodeBuilder, FrameRecord, LoadReport, RANDOM_SHIFT_PAD, REPLAY_DIR_NAME, ReplayBuffer,
    ReplayError, ReplaySpec, Shift, SkippedFile, StoredEpisode, shift_plane,
};
pub use schedule::{Schedule, ScheduleError};

mod concepts;
mod mask_sources;

pub use concepts::{
    CONCEPT_CACHE_FILE, ConceptError, ConceptExtractor, ConceptSource, LlmAnswer, LlmClient, LlmConfig, concept_prompt,
    extract_object_phrases, parse_python_list,
};
pub use mask_sources::{
    ConceptIou, EpisodeIou, ExternalConfig, ExternalMaskSource, GroundTruthMasks, IouReport, LabelledFrame, MaskSpec,
    PAPER_VISIBILITY_THRESHOLD_PX, PAPER_VLM_IOU, PROTOCOL_VERSION, PartShape, RecordedEpisode, ScenePart,
    SyntheticEpisodes, SyntheticNoise, SyntheticScene, VlmCalibration, VlmErrorProfile, VlmLike, VlmPreset,
    calibrate_vlm_severity, format_iou_table, iou_report, iou_report_redrawn, mask_source_from_spec, mask_source_seed,
    paper_vlm_iou, split_command_line,
};
