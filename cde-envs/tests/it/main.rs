//! Integration tests of `cde-envs` through its public API: the scripted policies solve every task,
//! random actions rarely do, the controller reaches its targets, the Lift grasp holds, the wrist
//! camera sees the task object, both looks draw the same masks, runs are deterministic, randomised
//! looks repeat per seed and keep the object ids, the kitchen draws its fingers at the reference's
//! scale without touching the physics, and the dense reward and exploration measures
//! follow their documented formulas.

mod common;
mod control;
mod determinism;
mod fingers;
mod look;
mod randomize;
mod shaping;
mod solves;
mod visibility;
mod vlm_presets;
