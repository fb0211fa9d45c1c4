//! The task registry: one file per task with its scene builder, reset distribution, success test
//! and scripted reference policy. `task(id)` is the only place that maps ids to tasks.

mod knob;
mod lift;
mod light_switch;
mod microwave;
mod slide_cabinet;

use glam::{DAffine3, DQuat, DVec3, Quat, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier3d::prelude::*;

use cde_core::TaskSpec;

use crate::config::{Burner, FingerVisual, ResolvedConfig, TaskDefaults, WorkspaceBox};
use crate::franka::{Franka, Joint1};
use crate::kinematics::{ARM_DOF, IkParams, clamp_to_limits};
use crate::kitchen::{self, Kitchen};
use crate::policy::ScriptedPolicy;
use crate::reward::{self, ExplorationMeasures};
use crate::world::World;

/// The moving object a task is about.
#[derive(Clone, Debug)]
pub(crate) enum TaskObject {
    /// An articulated kitchen part: its joint and body, and the point a hand acts on (body frame).
    Joint {
        joint: Joint1,
        body: RigidBodyHandle,
        grasp_in_body: Vec3,
    },
    /// The Lift cube, its collider and its visual (for the per-episode size).
    Cube {
        body: RigidBodyHandle,
        collider: ColliderHandle,
        visual: usize,
        half_size_m: f32,
    },
}

/// Measured state of the task object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ObjectState {
    pub q: f32,
    pub position: Vec3,
    pub rotation: Quat,
    pub grasp_point: Vec3,
    pub size_m: f32,
}

impl TaskObject {
    pub fn measure(&self, world: &World) -> ObjectState {
        match self {
            TaskObject::Joint {
                joint,
                body,
                grasp_in_body,
            } => {
                let pose = world.body_pose(*body);
                ObjectState {
                    q: joint.position(world),
                    position: pose.translation,
                    rotation: pose.rotation,
                    grasp_point: pose.transform_point(*grasp_in_body),
                    size_m: 0.0,
                }
            }
            TaskObject::Cube {
                body, half_size_m, ..
            } => {
                let pose = world.body_pose(*body);
                ObjectState {
                    q: pose.translation.z,
                    position: pose.translation,
                    rotation: pose.rotation,
                    grasp_point: pose.translation,
                    size_m: *half_size_m,
                }
            }
        }
    }
}

/// A task's physics state: the world, the arm, the task object and the arm's nominal reset
/// posture (before per-episode noise).
#[derive(Clone)]
pub(crate) struct TaskWorld {
    pub world: World,
    pub franka: Franka,
    pub object: TaskObject,
    pub reset_q: [f64; ARM_DOF],
    pub reset_finger_m: f32,
}

/// What differs between tasks.
pub(crate) trait Task: Send + Sync {
    /// The registry entry in `cde-core`.
    fn spec(&self) -> &'static TaskSpec;
    /// Control rate, step size, workspace, episode length.
    fn defaults(&self) -> TaskDefaults;
    /// The template world, arm at its nominal reset posture.
    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld;
    /// Per-episode randomisation of a fresh clone of the template (arm joint noise by default).
    fn randomize(&self, tw: &mut TaskWorld, rng: &mut ChaCha8Rng, cfg: &ResolvedConfig) {
        perturb_arm(tw, rng, cfg.joint_noise_rad);
    }
    /// The success test on the task object's coordinate (kitchen: the BONUS_THRESH band of D4RL
    /// `kitchen_envs.py`; Lift: [RS-lift _check_success]).
    fn is_success(&self, object: &ObjectState) -> bool;
    /// The task coordinate's progress from the reset pose (0) to the success threshold (1),
    /// clamped (see [`ExplorationMeasures::progress`]).
    fn progress(&self, object: &ObjectState) -> f32;
    /// The dense reward of a step whose sparse reward is `sparse` ([`crate::Shaping::Dense`]):
    /// the kitchen's `sparse + 0.25 reach + 0.5 progress` unless the task says otherwise.
    fn dense_reward(
        &self,
        sparse: f32,
        success: bool,
        measures: &ExplorationMeasures,
        tw: &TaskWorld,
    ) -> f32 {
        let _ = (success, tw);
        reward::kitchen_dense(sparse, measures)
    }
    /// Object ids whose pixels form each concept's mask, in the order of `spec().concepts`.
    fn concept_object_ids(&self) -> Vec<Vec<u16>>;
    /// The scripted reference policy.
    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy>;
}

/// The task for an id and config (the knob task reads `cfg.knob`).
pub(crate) fn task(id: &str, knob: Burner) -> cde_core::Result<Box<dyn Task>> {
    let spec = TaskSpec::get(id)?;
    Ok(match spec.id {
        "microwave" => Box::new(microwave::Microwave),
        "knob" => Box::new(knob::Knob { burner: knob }),
        "switch" => Box::new(light_switch::LightSwitch),
        "cabinet" => Box::new(slide_cabinet::SlideCabinet),
        "lift" => Box::new(lift::Lift),
        other => unreachable!("TaskSpec registers `{other}` but cde-envs has no task for it"),
    })
}

/// Gaussian noise on the arm's joints around the nominal reset posture, inside the limits.
pub(crate) fn perturb_arm(tw: &mut TaskWorld, rng: &mut ChaCha8Rng, sigma_rad: f32) {
    let mut q = tw.reset_q;
    if sigma_rad > 0.0 {
        let normal =
            Normal::new(0.0, f64::from(sigma_rad)).expect("sigma is checked positive and finite");
        for v in q.iter_mut() {
            *v += normal.sample(rng);
        }
        q = clamp_to_limits(&q, 0.01);
    }
    tw.franka
        .set_configuration(&mut tw.world, &q, tw.reset_finger_m);
    tw.franka.hold(&mut tw.world, &q, tw.reset_finger_m);
}

/// A uniform sample in `[lo, hi)`.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// Kitchen defaults: 12.5 Hz (frame_skip 40 x 2 ms [RPL-env]), 8 physics steps of 10 ms, 3 cm per
/// step (ASSUMPTION: the sources' end-effector speed per step is unknown), PSL's box (the RAPS/PSL
/// d4rl fork's `kitchen_multitask_v0.py`).
pub(crate) fn kitchen_defaults() -> TaskDefaults {
    TaskDefaults {
        control_period_s: 0.08,
        physics_substeps: 8,
        max_displacement_m: 0.03,
        workspace: WorkspaceBox {
            min_m: [-0.9, 0.0, 1.5],
            max_m: [0.7, 1.5, 3.25],
        },
        episode_steps: 280,
        reset_pitch_deg: 0.0,
        finger_visual: FingerVisual::KITCHEN,
    }
}

/// The kitchen with the arm at the kitchen's init EE position, the hand pitched down by
/// `pitch_deg` about world `x` from the init orientation (0 = the kitchen's init_qpos).
pub(crate) fn build_kitchen_world(
    cfg: &ResolvedConfig,
    select: impl Fn(&Kitchen) -> TaskObject,
) -> TaskWorld {
    let mut world = World::new(cfg.physics_dt_s(), cfg.solver_iterations);
    let kitchen = kitchen::build_kitchen(&mut world);
    let reset_q = kitchen_reset_posture(cfg.reset_pitch_deg);
    let franka = Franka::build(
        &mut world,
        kitchen::robot_base(),
        kitchen::KITCHEN_TCP_OFFSET_M,
        &cfg.arm,
        cfg.finger_visual,
        &reset_q,
        kitchen::KITCHEN_INIT_FINGER_M,
    );
    let object = select(&kitchen);
    TaskWorld {
        world,
        franka,
        object,
        reset_q,
        reset_finger_m: kitchen::KITCHEN_INIT_FINGER_M,
    }
}

/// The kitchen init_qpos, re-solved so that the hand keeps its init tool point but is pitched down
/// by `pitch_deg` (a deterministic IK from init_qpos).
pub(crate) fn kitchen_reset_posture(pitch_deg: f32) -> [f64; ARM_DOF] {
    let init = kitchen::kitchen_init_q_standard();
    if pitch_deg == 0.0 {
        return init;
    }
    let kin = crate::kinematics::PandaKinematics {
        base: kitchen::robot_base(),
        tcp_offset_m: kitchen::KITCHEN_TCP_OFFSET_M,
    };
    let fk = kin.forward(&init);
    let hand = DQuat::from_mat3(&fk.hand.matrix3);
    let pitched = DQuat::from_rotation_x(-f64::from(pitch_deg).to_radians()) * hand;
    let params = IkParams {
        max_iterations: 300,
        null_space_gain: 0.0,
        ..IkParams::default()
    };
    kin.solve(fk.tcp, pitched, &init, &init, &params).q
}

/// World-from-link-0 for a base at `position` turned by `yaw` about `z`.
pub(crate) fn base_pose(position: [f64; 3], yaw: f64) -> DAffine3 {
    DAffine3::from_translation(DVec3::from(position)) * DAffine3::from_rotation_z(yaw)
}

/// Kitchen success band: `|| (q, q / coupling) - goal || < 0.3` (D4RL `kitchen_envs.py` BONUS_THRESH), where the
/// second coordinate is the display joint the kitchen couples to the knob or switch.
pub(crate) fn kitchen_band(q: f32, goal: &[f32], coupling: Option<f32>) -> bool {
    const BONUS_THRESH: f32 = 0.3;
    let mut d2 = (q - goal[0]).powi(2);
    if let Some(c) = coupling {
        d2 += (q / c - goal[1]).powi(2);
    }
    d2.sqrt() < BONUS_THRESH
}

/// The edge of a kitchen success band nearest the reset coordinate 0 (every kitchen joint resets
/// at 0, outside its band): the coordinate between 0 and the band's centre where [`kitchen_band`]
/// turns true, by bisection to well below a micro-unit. [`kitchen_band`] holds at the result.
pub(crate) fn kitchen_band_edge(goal: &[f32], coupling: Option<f32>) -> f32 {
    let (mut outside, mut inside) = (0.0f32, goal[0]);
    assert!(
        !kitchen_band(outside, goal, coupling) && kitchen_band(inside, goal, coupling),
        "a kitchen band excludes the reset coordinate and holds at its centre"
    );
    for _ in 0..48 {
        let mid = 0.5 * (outside + inside);
        if kitchen_band(mid, goal, coupling) {
            inside = mid;
        } else {
            outside = mid;
        }
    }
    inside
}

/// Kitchen progress: the joint from 0 (reset) to the band's near edge, clamped to `[0, 1]`.
pub(crate) fn kitchen_progress(q: f32, goal: &[f32], coupling: Option<f32>) -> f32 {
    reward::progress_between(q, 0.0, kitchen_band_edge(goal, coupling))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitchen_band_edges_match_the_spec_thresholds() {
        // Band edges derived from D4RL's goals and BONUS_THRESH: microwave -0.45, top knob -0.62,
        // bottom knob -0.58, switch -0.391, cabinet 0.07 (the coupled ones rounded).
        let cases: [(&[f32], Option<f32>, f32, f32); 5] = [
            (&[-0.75], None, -0.45, 1e-5),
            (&[-0.92, -0.01], Some(174.0), -0.62, 5e-3),
            (&[-0.88, -0.01], Some(174.0), -0.58, 5e-3),
            (&[-0.69, -0.05], Some(14.0), -0.391, 2e-3),
            (&[0.37], None, 0.07, 1e-5),
        ];
        for (goal, coupling, spec, tolerance) in cases {
            let edge = kitchen_band_edge(goal, coupling);
            assert!(
                (edge - spec).abs() < tolerance,
                "{goal:?}: edge {edge}, spec {spec}"
            );
            assert!(kitchen_band(edge, goal, coupling));
            assert_eq!(kitchen_progress(edge, goal, coupling), 1.0);
            assert_eq!(kitchen_progress(0.0, goal, coupling), 0.0);
            // Just short of the edge: not yet a success, progress just below 1.
            let short = 0.999 * edge;
            assert!(!kitchen_band(short, goal, coupling));
            let p = kitchen_progress(short, goal, coupling);
            assert!(p < 1.0 && p > 0.99, "{p}");
        }
    }

    #[test]
    fn every_registered_task_has_an_implementation() {
        for spec in TaskSpec::all() {
            let task = task(spec.id, Burner::Top).unwrap();
            assert_eq!(task.spec().id, spec.id);
            assert_eq!(task.concept_object_ids().len(), spec.concepts.len());
        }
        let err = task("kettle", Burner::Top)
            .err()
            .expect("kettle is no CDE task")
            .to_string();
        assert!(err.contains("valid tasks are"), "{err}");
    }

    #[test]
    fn kitchen_bands_match_the_spec() {
        // Microwave: |q + 0.75| < 0.3.
        assert!(kitchen_band(-0.75, &[-0.75], None));
        assert!(kitchen_band(-1.04, &[-0.75], None));
        assert!(!kitchen_band(-1.06, &[-0.75], None));
        assert!(!kitchen_band(-0.44, &[-0.75], None));
        // Top knob, coupled 1/174 to its burner: (-1.22, -0.62) rad (derived).
        assert!(kitchen_band(-0.63, &[-0.92, -0.01], Some(174.0)));
        assert!(!kitchen_band(-0.61, &[-0.92, -0.01], Some(174.0)));
        assert!(!kitchen_band(-1.23, &[-0.92, -0.01], Some(174.0)));
        // Switch, coupled 1/14: q <= -0.391 (derived).
        assert!(kitchen_band(-0.40, &[-0.69, -0.05], Some(14.0)));
        assert!(!kitchen_band(-0.38, &[-0.69, -0.05], Some(14.0)));
        assert!(kitchen_band(-0.70, &[-0.69, -0.05], Some(14.0)));
    }

    #[test]
    fn the_pitched_kitchen_reset_keeps_the_tool_point() {
        let kin = crate::kinematics::PandaKinematics {
            base: kitchen::robot_base(),
            tcp_offset_m: kitchen::KITCHEN_TCP_OFFSET_M,
        };
        let init = kin.forward(&kitchen::kitchen_init_q_standard());
        let pitched = kin.forward(&kitchen_reset_posture(35.0));
        assert!((init.tcp - pitched.tcp).length() < 1e-3);
        let tilt = pitched.hand.matrix3.z_axis.z.asin().to_degrees();
        let tilt0 = init.hand.matrix3.z_axis.z.asin().to_degrees();
        assert!(
            (tilt0 - tilt - 35.0).abs() < 1.0,
            "approach axis pitched from {tilt0} to {tilt} degrees"
        );
    }
}
