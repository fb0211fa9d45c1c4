//! Privileged state and the scripted reference policies that read it.
//!
//! A scripted policy sees what the agent never does (joint angles, the task object's pose, the
//! controller's target) and turns it into the agent's own action space, so a solve proves that the
//! task can be done through `(dx, dy, dz, gripper)` alone. The concept team also reads
//! [`PrivilegedState`] for mask/IoU analysis.

use cde_core::{Action, Result};
use glam::{Quat, Vec3};

/// Read-only ground truth of an env at the current step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrivilegedState {
    /// Task id.
    pub task: &'static str,
    /// Steps taken in this episode.
    pub step: u32,
    /// Measured tool point (between the fingertips), world (m).
    pub tcp_m: Vec3,
    /// The controller's Cartesian target (m); an action moves this, not the tool point.
    pub tcp_target_m: Vec3,
    /// Target displacement per step for an action component of 1 (m).
    pub max_displacement_m: f32,
    /// Measured opening of each finger (m, 0 closed .. 0.04 open).
    pub finger_opening_m: [f32; 2],
    /// Measured arm joint angles (rad, standard Panda convention).
    pub arm_q_rad: [f32; 7],
    /// The task object's coordinate: door, knob or lever angle (rad), slide opening (m), or the
    /// cube's centre height (m).
    pub object_q: f32,
    /// Origin of the task object's body (hinge / knob centre / pivot / door / cube centre), world.
    pub object_position_m: Vec3,
    /// Orientation of the task object's body.
    pub object_rotation: Quat,
    /// The point a hand acts on: handle centre, knob bar centre, lever end, cube centre (world).
    pub grasp_point_m: Vec3,
    /// Cube half-size (m); 0 for the kitchen.
    pub object_half_size_m: f32,
    /// The success test holds now.
    pub success: bool,
    /// The success test has held at some step of this episode.
    pub succeeded: bool,
}

/// A waypoint policy over privileged state.
pub trait ScriptedPolicy: Send {
    /// Forgets the episode (call at every env reset).
    fn reset(&mut self);
    /// The action for this state.
    fn act(&mut self, state: &PrivilegedState) -> Result<Action>;
}

/// The action components that move the controller target towards `goal` as fast as allowed.
pub(crate) fn towards(state: &PrivilegedState, goal: Vec3) -> [f32; 3] {
    let d = (goal - state.tcp_target_m) / state.max_displacement_m;
    // Scale the whole vector, not per axis, so the path stays straight.
    let d = if d.abs().max_element() > 1.0 {
        d / d.abs().max_element()
    } else {
        d
    };
    [d.x, d.y, d.z]
}

/// One leg of a waypoint script: go to a point with the gripper at a setting, until near it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Leg {
    pub goal: Vec3,
    pub gripper: f32,
    pub tolerance_m: f32,
}

/// Gripper settings.
pub(crate) const OPEN: f32 = -1.0;
pub(crate) const CLOSED: f32 = 1.0;

impl Leg {
    /// The action for this leg and whether the tool point has arrived.
    pub fn drive(&self, state: &PrivilegedState) -> (Action, bool) {
        let [dx, dy, dz] = towards(state, self.goal);
        let arrived = (state.tcp_m - self.goal).length() < self.tolerance_m;
        (Action::new(vec![dx, dy, dz, self.gripper]), arrived)
    }
}

/// Holds still with the gripper at a setting.
pub(crate) fn hold(gripper: f32) -> Action {
    Action::new(vec![0.0, 0.0, 0.0, gripper])
}
