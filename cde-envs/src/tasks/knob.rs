//! Knob: turn a burner knob to -0.92 rad (top burner, band (-1.22, -0.62)) or -0.88 rad (bottom
//! burner, band (-1.18, -0.58)) [D4RL OBS_ELEMENT_GOALS; bands derived with RPL-assets' 1/174
//! burner coupling]. The knob turns about world `-y`; its grip bar is vertical at 0 (ASSUMPTION)
//! and its upper end swings towards world `+x` as the knob opens.
//!
//! Scripted solve: with the fingers closed into a paddle, push the bar sideways until the knob is
//! past the goal, then back off. The 20 cm wide hand must stay clear of the light-switch lever
//! (14 cm left of the knobs, at the height between them), so the top knob is pushed at its upper
//! half from the left (the upper end swings towards `+x`) with the hand above the lever, and the
//! bottom knob at its lower half from the right with the hand below it.

use cde_core::{Action, Result, TaskSpec};
use glam::Vec3;

use super::{
    ObjectState, Task, TaskObject, TaskWorld, build_kitchen_world, kitchen_band, kitchen_defaults,
    kitchen_progress,
};
use crate::config::{Burner, ResolvedConfig, TaskDefaults};
use crate::kitchen::KNOB_BAR_Z_M;
use crate::policy::{CLOSED, Leg, PrivilegedState, ScriptedPolicy, hold, towards};
use crate::world::object_ids;

/// The knob's display burner moves 1/174 of the knob angle (joint equality in the XML).
const BURNER_COUPLING: f32 = 174.0;

pub(crate) struct Knob {
    pub burner: Burner,
}

impl Knob {
    fn goal(&self) -> [f32; 2] {
        match self.burner {
            Burner::Top => [-0.92, -0.01],
            Burner::Bottom => [-0.88, -0.01],
        }
    }
}

impl Task for Knob {
    fn spec(&self) -> &'static TaskSpec {
        TaskSpec::get("knob").expect("registered in cde-core")
    }

    fn defaults(&self) -> TaskDefaults {
        kitchen_defaults()
    }

    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld {
        let burner = self.burner;
        build_kitchen_world(cfg, move |k| {
            let (joint, body) = match burner {
                Burner::Top => (k.knob_top, k.knob_top_body),
                Burner::Bottom => (k.knob_bottom, k.knob_bottom_body),
            };
            TaskObject::Joint {
                joint,
                body,
                grasp_in_body: Vec3::new(0.0, 0.0, KNOB_BAR_Z_M),
            }
        })
    }

    fn is_success(&self, object: &ObjectState) -> bool {
        kitchen_band(object.q, &self.goal(), Some(BURNER_COUPLING))
    }

    fn progress(&self, object: &ObjectState) -> f32 {
        kitchen_progress(object.q, &self.goal(), Some(BURNER_COUPLING))
    }

    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        match self.burner {
            Burner::Top => vec![vec![object_ids::KNOB_TOP]],
            Burner::Bottom => vec![vec![object_ids::KNOB_BOTTOM]],
        }
    }

    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        Box::new(match self.burner {
            Burner::Top => PushPolicy::top_knob(),
            Burner::Bottom => PushPolicy::bottom_knob(),
        })
    }
}

/// Phases of a push solve (knob, switch, slide cabinet).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Phase {
    #[default]
    Above,
    Insert,
    Push,
    Retreat,
    Done,
}

/// A push along world `x`: go to a start point beside the grasp point, sweep, back off along `-y`.
///
/// `start` and `lead` are offsets from the grasp point; the push ends when `done(object_q)`.
#[derive(Debug)]
pub(crate) struct PushPolicy {
    /// Offset from the grasp point where the push starts (m).
    start: Vec3,
    /// Offset of the first waypoint, in front of the start (m).
    clearance: Vec3,
    /// Push direction (unit) and lead of the target ahead of the start point (m).
    direction: Vec3,
    /// Largest target motion per step while pushing (m).
    push_step_m: f32,
    /// The push is over when this holds for the object coordinate.
    done: fn(f32) -> bool,
    phase: Phase,
    /// The tool point goal of the push phase (advances each step).
    push_goal: Vec3,
    retreat_goal: Vec3,
    steps_in_phase: u32,
}

impl PushPolicy {
    fn new(
        start: Vec3,
        clearance: Vec3,
        direction: Vec3,
        push_step_m: f32,
        done: fn(f32) -> bool,
    ) -> Self {
        PushPolicy {
            start,
            clearance,
            direction,
            push_step_m,
            done,
            phase: Phase::Above,
            push_goal: Vec3::ZERO,
            retreat_goal: Vec3::ZERO,
            steps_in_phase: 0,
        }
    }

    /// Top knob: start 4.2 cm left of the bar centre, 3 cm above it, at the bar's depth; push right.
    pub fn top_knob() -> Self {
        PushPolicy::new(
            Vec3::new(-0.042, 0.0, 0.03),
            Vec3::new(0.0, -0.08, 0.0),
            Vec3::X,
            0.006,
            |q| q < -0.9,
        )
    }

    /// Bottom knob: start 4.2 cm right of the bar centre, 3 cm below it; push left.
    pub fn bottom_knob() -> Self {
        PushPolicy::new(
            Vec3::new(0.042, 0.0, -0.03),
            Vec3::new(0.0, -0.08, 0.0),
            Vec3::NEG_X,
            0.006,
            |q| q < -0.86,
        )
    }

    /// Light switch: start right of the lever end; push left.
    pub fn light_switch() -> Self {
        PushPolicy::new(
            Vec3::new(0.06, 0.012, 0.0),
            Vec3::new(0.0, -0.08, 0.0),
            Vec3::NEG_X,
            0.008,
            |q| q < -0.55,
        )
    }

    /// Slide cabinet: start left of the handle; push right.
    pub fn slide_cabinet() -> Self {
        PushPolicy::new(
            Vec3::new(-0.047, 0.0, 0.0),
            Vec3::new(0.0, -0.08, 0.0),
            Vec3::X,
            0.012,
            |q| q > 0.22,
        )
    }
}

impl ScriptedPolicy for PushPolicy {
    fn reset(&mut self) {
        self.phase = Phase::Above;
        self.steps_in_phase = 0;
    }

    fn act(&mut self, s: &PrivilegedState) -> Result<Action> {
        self.steps_in_phase += 1;
        let start = s.grasp_point_m + self.start;
        let action = match self.phase {
            Phase::Above => {
                let leg = Leg {
                    goal: start + self.clearance,
                    gripper: CLOSED,
                    tolerance_m: 0.015,
                };
                let (action, arrived) = leg.drive(s);
                if arrived {
                    self.phase = Phase::Insert;
                    self.steps_in_phase = 0;
                }
                action
            }
            Phase::Insert => {
                let leg = Leg {
                    goal: start,
                    gripper: CLOSED,
                    tolerance_m: 0.006,
                };
                let (action, arrived) = leg.drive(s);
                if arrived || self.steps_in_phase > 20 {
                    self.phase = Phase::Push;
                    self.push_goal = s.tcp_target_m;
                    self.steps_in_phase = 0;
                }
                action
            }
            Phase::Push => {
                if (self.done)(s.object_q) || self.steps_in_phase > 60 {
                    self.phase = Phase::Retreat;
                    self.retreat_goal = s.tcp_m + self.clearance;
                    hold(CLOSED)
                } else {
                    self.push_goal += self.direction * self.push_step_m;
                    // Never let the goal run more than 3 cm ahead of the hand.
                    let ahead = (self.push_goal - s.tcp_m).dot(self.direction);
                    if ahead > 0.03 {
                        self.push_goal -= self.direction * (ahead - 0.03);
                    }
                    let [dx, dy, dz] = towards(s, self.push_goal);
                    Action::new(vec![dx, dy, dz, CLOSED])
                }
            }
            Phase::Retreat => {
                let leg = Leg {
                    goal: self.retreat_goal,
                    gripper: CLOSED,
                    tolerance_m: 0.01,
                };
                let (action, arrived) = leg.drive(s);
                if arrived {
                    self.phase = Phase::Done;
                }
                action
            }
            Phase::Done => hold(CLOSED),
        };
        Ok(action)
    }
}
