//! The fingers as the reference draws them (`finger_visual`): the kitchen's 1.75-scaled finger
//! meshes cover more of the wrist view than the collision pads, Lift keeps its pads, and the
//! choice changes what the camera sees, never the physics.

use cde_core::Env;
use cde_envs::{EnvConfig, FingerVisual, TaskEnv, make_env, object_ids};

use crate::common::{random_action, renderer, rng};

fn env(task: &str, finger_visual: Option<FingerVisual>) -> TaskEnv {
    let cfg = EnvConfig {
        finger_visual,
        ..EnvConfig::default()
    };
    make_env(task, &cfg, Some(renderer())).unwrap()
}

/// Pixels of the current frame that show the robot.
fn robot_pixels(env: &TaskEnv) -> usize {
    let frame = renderer().render(&env.scene().unwrap()).unwrap();
    frame
        .ids
        .iter()
        .filter(|&&id| id == object_ids::ROBOT)
        .count()
}

#[test]
fn kitchen_fingers_are_the_reference_meshes_and_lift_keeps_its_pads() {
    for task in ["microwave", "knob", "switch", "cabinet"] {
        let (mut meshes, mut pads) = (env(task, None), env(task, Some(FingerVisual::Pad)));
        let mut larger = 0;
        for seed in 0..3 {
            meshes.reset(seed).unwrap();
            pads.reset(seed).unwrap();
            let (m, p) = (robot_pixels(&meshes), robot_pixels(&pads));
            assert!(
                m >= p,
                "{task} seed {seed}: the scaled fingers cover {m} px, the pads {p}"
            );
            larger += usize::from(m > p);
        }
        assert!(
            larger > 0,
            "{task}: the 1.75-scaled fingers never showed larger than the pads"
        );
        let explicit = env(task, Some(FingerVisual::KITCHEN)).reset(1).unwrap();
        assert_eq!(
            meshes.reset(1).unwrap().rgb,
            explicit.rgb,
            "{task}: None is the kitchen's mesh"
        );
    }
    let (mut default, mut pads) = (env("lift", None), env("lift", Some(FingerVisual::Pad)));
    assert_eq!(
        default.reset(2).unwrap().rgb,
        pads.reset(2).unwrap().rgb,
        "Lift draws its pads"
    );
}

#[test]
fn the_finger_visual_changes_frames_never_physics() {
    for task in ["knob", "lift"] {
        let mut meshes = env(task, Some(FingerVisual::KITCHEN));
        let mut pads = env(task, Some(FingerVisual::Pad));
        let (a, b) = (meshes.reset(3).unwrap(), pads.reset(3).unwrap());
        let mut frames_differ = a.rgb != b.rgb;
        let mut actions = rng(11);
        for t in 0..25 {
            let action = random_action(&mut actions);
            let (a, b) = (meshes.step(&action).unwrap(), pads.step(&action).unwrap());
            frames_differ |= a.obs.rgb != b.obs.rgb;
            let (p, q) = (meshes.privileged(), pads.privileged());
            assert_eq!(p.arm_q_rad, q.arm_q_rad, "{task} step {t}: the arm");
            assert_eq!(
                p.finger_opening_m, q.finger_opening_m,
                "{task} step {t}: the fingers"
            );
            assert_eq!(p.object_q, q.object_q, "{task} step {t}: the task object");
            assert_eq!(p.object_position_m, q.object_position_m, "{task} step {t}");
            assert_eq!(a.reward, b.reward, "{task} step {t}: the reward");
        }
        assert!(
            frames_differ,
            "{task}: the scaled fingers never showed in 26 frames"
        );
    }
}

#[test]
fn finger_visual_spellings_and_a_bad_scale_naming_the_field() {
    let pad: EnvConfig = serde_json::from_str(r#"{"finger_visual": "pad"}"#).unwrap();
    assert_eq!(pad.finger_visual, Some(FingerVisual::Pad));
    let mesh: EnvConfig =
        serde_json::from_str(r#"{"finger_visual": {"mesh": {"scale": [1.75, 1.0, 1.75]}}}"#)
            .unwrap();
    assert_eq!(mesh.finger_visual, Some(FingerVisual::KITCHEN));
    assert!(serde_json::from_str::<EnvConfig>(r#"{"finger_visual": "large"}"#).is_err());
    for scale in [[0.0, 1.0, 1.0], [1.0, f32::NAN, 1.0], [1.0, 1.0, 5.0]] {
        let cfg = EnvConfig {
            finger_visual: Some(FingerVisual::Mesh { scale }),
            ..EnvConfig::without_render()
        };
        let error = make_env("knob", &cfg, None)
            .err()
            .expect("a bad scale is refused")
            .to_string();
        assert!(
            error.contains("finger_visual.mesh.scale"),
            "{scale:?}: {error}"
        );
    }
}
