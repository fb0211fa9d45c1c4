//! Cabinet: slide the cabinet door open past 0.07 m (goal 0.37, band |q - 0.37| < 0.3 inside the
//! 0..0.44 range; [D4RL OBS_ELEMENT_GOALS, BONUS_THRESH], [RPL-assets slidecabinet]). The door
//! slides along world `+x`; its handle is 0.8 m above the base.
//!
//! Scripted solve: with the fingers closed, come in left of the handle and push it right.

use cde_core::TaskSpec;
use glam::Vec3;

use super::knob::PushPolicy;
use super::{
    ObjectState, Task, TaskObject, TaskWorld, build_kitchen_world, kitchen_band, kitchen_defaults,
    kitchen_progress,
};
use crate::config::{ResolvedConfig, TaskDefaults};
use crate::kitchen::SLIDE_HANDLE_IN_DOOR_M;
use crate::policy::ScriptedPolicy;
use crate::world::object_ids;

/// Band centre (m) [D4RL OBS_ELEMENT_GOALS].
const GOAL_M: f32 = 0.37;

pub(crate) struct SlideCabinet;

impl Task for SlideCabinet {
    fn spec(&self) -> &'static TaskSpec {
        TaskSpec::get("cabinet").expect("registered in cde-core")
    }

    fn defaults(&self) -> TaskDefaults {
        kitchen_defaults()
    }

    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld {
        build_kitchen_world(cfg, |k| TaskObject::Joint {
            joint: k.slide,
            body: k.slide_body,
            grasp_in_body: Vec3::from(SLIDE_HANDLE_IN_DOOR_M),
        })
    }

    fn is_success(&self, object: &ObjectState) -> bool {
        kitchen_band(object.q, &[GOAL_M], None)
    }

    fn progress(&self, object: &ObjectState) -> f32 {
        kitchen_progress(object.q, &[GOAL_M], None)
    }

    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        vec![vec![object_ids::SLIDE_HANDLE]]
    }

    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        Box::new(PushPolicy::slide_cabinet())
    }
}
