//! Integration tests of `cde-envs` through its public API: the scripted policies solve every task,
//! random actions rarely do, the controller reaches its targets, the Lift grasp holds, the wrist
//! camera sees the task object, and runs are deterministic.

mod common;
mod control;
mod determinism;
mod solves;
mod visibility;
mod vlm_presets;
