//! Microwave: open the door to -0.75 rad (success band (-1.05, -0.45) [D4RL OBS_ELEMENT_GOALS, BONUS_THRESH]).
//!
//! Scripted solve: straddle the vertical handle bar with the open fingers, close, pull the handle
//! along the door's arc about the hinge until the door is past -0.72 rad, let go, back off.

use cde_core::{Action, Result, TaskSpec};
use glam::{Quat, Vec3};

use super::{
    ObjectState, Task, TaskObject, TaskWorld, build_kitchen_world, kitchen_band, kitchen_defaults,
    kitchen_progress,
};
use crate::config::{ResolvedConfig, TaskDefaults};
use crate::kitchen::{MICROWAVE_HANDLE_IN_DOOR_M, MICROWAVE_YAW_RAD, microwave_handle_at};
use crate::policy::{CLOSED, Leg, OPEN, PrivilegedState, ScriptedPolicy, hold, towards};
use crate::world::object_ids;

/// Success-band centre (rad) [D4RL OBS_ELEMENT_GOALS].
const GOAL_RAD: f32 = -0.75;
/// Default reset pitch (degrees): see `EnvConfig::reset_pitch_deg`.
pub(crate) const MICROWAVE_RESET_PITCH_DEG: f32 = 35.0;

pub(crate) struct Microwave;

impl Task for Microwave {
    fn spec(&self) -> &'static TaskSpec {
        TaskSpec::get("microwave").expect("registered in cde-core")
    }

    fn defaults(&self) -> TaskDefaults {
        TaskDefaults {
            reset_pitch_deg: MICROWAVE_RESET_PITCH_DEG,
            ..kitchen_defaults()
        }
    }

    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld {
        build_kitchen_world(cfg, |k| TaskObject::Joint {
            joint: k.microwave,
            body: k.microwave_door,
            grasp_in_body: Vec3::from(MICROWAVE_HANDLE_IN_DOOR_M),
        })
    }

    fn is_success(&self, object: &ObjectState) -> bool {
        kitchen_band(object.q, &[GOAL_RAD], None)
    }

    fn progress(&self, object: &ObjectState) -> f32 {
        kitchen_progress(object.q, &[GOAL_RAD], None)
    }

    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        vec![vec![object_ids::MICROWAVE_HANDLE]]
    }

    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        Box::new(MicrowavePolicy::default())
    }
}

/// Phases of the scripted microwave solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Phase {
    #[default]
    PreGrasp,
    Approach,
    Close,
    Pull,
    Release,
    Retreat,
    Done,
}

#[derive(Debug, Default)]
struct MicrowavePolicy {
    phase: Phase,
    timer: u32,
    retreat_goal: Vec3,
}

/// Unit normal of the door's front face at door angle `q` (pointing away from the microwave).
fn door_outward(q: f32) -> Vec3 {
    Quat::from_rotation_z(MICROWAVE_YAW_RAD + q) * Vec3::NEG_Y
}

impl ScriptedPolicy for MicrowavePolicy {
    fn reset(&mut self) {
        *self = MicrowavePolicy::default();
    }

    fn act(&mut self, s: &PrivilegedState) -> Result<Action> {
        let q = s.object_q;
        self.timer += 1;
        let action = match self.phase {
            Phase::PreGrasp => {
                let leg = Leg {
                    goal: s.grasp_point_m + 0.10 * door_outward(q),
                    gripper: OPEN,
                    tolerance_m: 0.015,
                };
                let (action, arrived) = leg.drive(s);
                if arrived {
                    self.phase = Phase::Approach;
                    self.timer = 0;
                }
                action
            }
            Phase::Approach => {
                let leg = Leg {
                    goal: s.grasp_point_m,
                    gripper: OPEN,
                    tolerance_m: 0.008,
                };
                let (action, arrived) = leg.drive(s);
                // The open fingers straddle the bar with 2 cm to spare on each side, so a hand held
                // up a centimetre by the handle's standoffs still closes around it.
                if arrived || self.timer > 15 {
                    self.phase = Phase::Close;
                    self.timer = 0;
                }
                action
            }
            Phase::Close => {
                if self.timer >= 6 {
                    self.phase = Phase::Pull;
                    self.timer = 0;
                }
                let [dx, dy, dz] = towards(s, s.grasp_point_m);
                Action::new(vec![dx, dy, dz, CLOSED])
            }
            Phase::Pull => {
                // Stop a little past the band's centre (or when the arm is at the end of its reach).
                if q < GOAL_RAD + 0.03 || self.timer > 80 {
                    self.phase = Phase::Release;
                    self.timer = 0;
                }
                // Lead the handle along its arc; the controller's leash turns the lead into a pull.
                let goal = microwave_handle_at(q - 0.12);
                let [dx, dy, dz] = towards(s, goal);
                Action::new(vec![dx, dy, dz, CLOSED])
            }
            Phase::Release => {
                if self.timer >= 4 {
                    self.phase = Phase::Retreat;
                    self.timer = 0;
                    self.retreat_goal = s.tcp_m + 0.12 * door_outward(q);
                }
                hold(OPEN)
            }
            Phase::Retreat => {
                let leg = Leg {
                    goal: self.retreat_goal,
                    gripper: OPEN,
                    tolerance_m: 0.01,
                };
                let (action, arrived) = leg.drive(s);
                if arrived || self.timer > 15 {
                    self.phase = Phase::Done;
                }
                action
            }
            Phase::Done => hold(OPEN),
        };
        Ok(action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitchen::MICROWAVE_HINGE_M;

    #[test]
    fn the_handle_arc_matches_the_spec() {
        // Derived [RPL-assets microwave_chain]: at q = -0.75 the handle moves from (-0.642, 0.492)
        // to about (-0.747, 0.151).
        let closed = microwave_handle_at(0.0);
        assert!(
            (closed - Vec3::new(-0.642, 0.4925, MICROWAVE_HINGE_M[2])).length() < 2e-3,
            "{closed}"
        );
        let open = microwave_handle_at(GOAL_RAD);
        assert!(
            (open.truncate() - glam::Vec2::new(-0.747, 0.151)).length() < 5e-3,
            "{open}"
        );
    }
}
