//! Switch: turn the light-switch lever past -0.391 rad (goal -0.69, coupled 1/14 to the light's
//! slide; [D4RL OBS_ELEMENT_GOALS, RPL-assets]). The lever turns about a vertical pivot; its end
//! swings towards world `-x`.
//!
//! Scripted solve: with the fingers closed, come in right of the lever end and push it left.

use cde_core::TaskSpec;
use glam::Vec3;

use super::knob::PushPolicy;
use super::{
    ObjectState, Task, TaskObject, TaskWorld, build_kitchen_world, kitchen_band, kitchen_defaults,
    kitchen_progress,
};
use crate::config::{ResolvedConfig, TaskDefaults};
use crate::kitchen::{SWITCH_LEVER_AXIS, SWITCH_LEVER_CENTRE_M, SWITCH_LEVER_HALF_M};
use crate::policy::ScriptedPolicy;
use crate::world::object_ids;

/// The light's display slide moves 1/14 of the lever angle.
const LIGHT_COUPLING: f32 = 14.0;
/// Band centre (lever rad, light m) [D4RL OBS_ELEMENT_GOALS].
const GOAL: [f32; 2] = [-0.69, -0.05];

pub(crate) struct LightSwitch;

impl Task for LightSwitch {
    fn spec(&self) -> &'static TaskSpec {
        TaskSpec::get("switch").expect("registered in cde-core")
    }

    fn defaults(&self) -> TaskDefaults {
        kitchen_defaults()
    }

    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld {
        // The hand acts a little inside the lever's end cap.
        let grasp = Vec3::from(SWITCH_LEVER_CENTRE_M)
            + Vec3::from(SWITCH_LEVER_AXIS) * (0.5 * SWITCH_LEVER_HALF_M);
        build_kitchen_world(cfg, |k| TaskObject::Joint {
            joint: k.switch,
            body: k.switch_body,
            grasp_in_body: grasp,
        })
    }

    fn is_success(&self, object: &ObjectState) -> bool {
        kitchen_band(object.q, &GOAL, Some(LIGHT_COUPLING))
    }

    fn progress(&self, object: &ObjectState) -> f32 {
        kitchen_progress(object.q, &GOAL, Some(LIGHT_COUPLING))
    }

    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        vec![vec![object_ids::LIGHT_SWITCH]]
    }

    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        Box::new(PushPolicy::light_switch())
    }
}
