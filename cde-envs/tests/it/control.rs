//! The controller: targets inside the workspace are reached within 1 cm; the Lift grasp holds;
//! bad actions are refused.

use cde_core::{Action, Env, Error};
use glam::Vec3;

use crate::common::{ALL_TASKS, rng, state_env};

/// Drives the controller target to `goal` and lets it settle; returns the final tool point error.
fn reach(env: &mut cde_envs::TaskEnv, goal: Vec3, steps: u32) -> f32 {
    for _ in 0..steps {
        let s = env.privileged();
        let d = (goal - s.tcp_target_m) / s.max_displacement_m;
        let d = if d.abs().max_element() > 1.0 {
            d / d.abs().max_element()
        } else {
            d
        };
        env.step(&Action::new(vec![d.x, d.y, d.z, -1.0])).unwrap();
    }
    (env.privileged().tcp_m - goal).length()
}

#[test]
fn commanded_targets_in_the_workspace_are_reached_within_a_centimetre() {
    use rand::Rng;
    let mut r = rng(5);
    // Lift: anywhere over the table, from 5 to 35 cm above it (the workspace box without its
    // outermost 10 cm, where the downward-pointing hand runs into the arm's reach).
    let mut env = state_env("lift");
    for seed in 0..6 {
        env.reset(seed).unwrap();
        let goal = Vec3::new(
            r.random_range(-0.25..0.25),
            r.random_range(-0.25..0.25),
            r.random_range(0.85..1.15),
        );
        let error = reach(&mut env, goal, 40);
        assert!(
            error < 0.01,
            "lift seed {seed}: target {goal} missed by {error} m"
        );
    }
    // Kitchen: free space in front of the appliances, within 12 cm of the reset tool point.
    for task in ["switch", "microwave"] {
        let mut env = state_env(task);
        for seed in 0..3 {
            env.reset(seed).unwrap();
            let start = env.privileged().tcp_m;
            let offset = Vec3::new(
                r.random_range(-0.12..0.12),
                r.random_range(-0.12..0.0),
                r.random_range(-0.05..0.12),
            );
            let goal = start + offset;
            let error = reach(&mut env, goal, 30);
            assert!(
                error < 0.01,
                "{task} seed {seed}: target {goal} missed by {error} m"
            );
        }
    }
}

#[test]
fn lift_grasp_holds_the_cube_for_two_seconds() {
    let mut env = state_env("lift");
    env.reset(11).unwrap();
    let cube = env.privileged().grasp_point_m;
    reach(&mut env, cube + Vec3::new(0.0, 0.0, 0.08), 20);
    reach(&mut env, cube, 20);
    for _ in 0..8 {
        env.step(&Action::new(vec![0.0, 0.0, 0.0, 1.0])).unwrap();
    }
    // Lift 20 cm.
    let lifted = env.privileged().tcp_target_m + Vec3::new(0.0, 0.0, 0.20);
    for _ in 0..20 {
        let s = env.privileged();
        let d = ((lifted - s.tcp_target_m) / s.max_displacement_m)
            .clamp(Vec3::splat(-1.0), Vec3::splat(1.0));
        env.step(&Action::new(vec![d.x, d.y, d.z, 1.0])).unwrap();
    }
    let start_z = cube.z;
    let held = env.privileged();
    assert!(
        held.grasp_point_m.z > start_z + 0.18,
        "cube only at {} m after lifting 20 cm",
        held.grasp_point_m.z
    );
    // Hold 2 s (40 steps of 50 ms) without dropping it.
    let steps = (2.0 / env.control_period_s()).round() as u32;
    for _ in 0..steps {
        let step = env.step(&Action::new(vec![0.0, 0.0, 0.0, 1.0])).unwrap();
        assert!(step.info.success);
        let s = env.privileged();
        assert!(
            (s.grasp_point_m - s.tcp_m).length() < 0.03,
            "cube slipped out of the hand: {:?} vs {:?}",
            s.grasp_point_m,
            s.tcp_m
        );
    }
    assert!(env.privileged().grasp_point_m.z > start_z + 0.17);
}

#[test]
fn bad_actions_are_errors() {
    for task in ALL_TASKS {
        let mut env = state_env(task);
        env.reset(0).unwrap();
        let err = env
            .step(&Action::new(vec![0.0, f32::NAN, 0.0, 0.0]))
            .unwrap_err();
        assert!(
            matches!(err, Error::NonFiniteAction { index: 1, .. }),
            "{task}: {err}"
        );
        let err = env.step(&Action::new(vec![0.0; 3])).unwrap_err();
        assert!(
            matches!(
                err,
                Error::ActionLength {
                    expected: 4,
                    got: 3
                }
            ),
            "{task}: {err}"
        );
        // Out-of-box values are clipped, not refused.
        env.step(&Action::new(vec![5.0, -5.0, 2.0, 9.0])).unwrap();
    }
}

#[test]
fn reward_modes_and_termination_follow_the_config() {
    use cde_envs::{EnvConfig, RewardMode, make_env};
    let run = |cfg: EnvConfig| {
        let mut env = make_env("switch", &cfg, None).unwrap();
        let mut policy = env.scripted_policy();
        env.reset(2).unwrap();
        let (mut total, mut success_steps, mut terminated_at) = (0.0, 0, None);
        for t in 0..env.episode_steps() {
            let step = env.step(&policy.act(&env.privileged()).unwrap()).unwrap();
            total += step.reward;
            success_steps += u32::from(step.info.success);
            assert_eq!(step.obs.success, step.info.success);
            if step.done() {
                if step.terminated {
                    terminated_at = Some(t);
                }
                assert!(
                    step.terminated || t + 1 == env.episode_steps(),
                    "an episode ends by success or by the time limit"
                );
                break;
            }
        }
        (total, success_steps, terminated_at)
    };
    let (per_step, steps_in_band, end) = run(EnvConfig::without_render());
    assert!(steps_in_band > 1 && end.is_none());
    assert_eq!(
        per_step, steps_in_band as f32,
        "per-step reward pays every successful step"
    );
    let (once, _, _) = run(EnvConfig {
        reward: RewardMode::Once,
        ..EnvConfig::without_render()
    });
    assert_eq!(once, 1.0, "one-shot reward pays the first success only");
    let (_, in_band, end) = run(EnvConfig {
        terminate_on_success: true,
        ..EnvConfig::without_render()
    });
    assert!(
        end.is_some() && in_band == 1,
        "terminate_on_success ends the episode at its first success"
    );
}

#[test]
fn configs_with_bad_values_or_renderers_are_refused() {
    use cde_envs::{EnvConfig, make_env};
    let cfg = EnvConfig {
        physics_substeps: Some(0),
        ..EnvConfig::without_render()
    };
    let err = make_env("lift", &cfg, None)
        .err()
        .expect("zero substeps are refused")
        .to_string();
    assert!(err.contains("physics_substeps"), "{err}");
    let err = make_env("lift", &EnvConfig::default(), None)
        .err()
        .expect("render without a renderer")
        .to_string();
    assert!(err.contains("no renderer was given"), "{err}");
    let err = make_env("kettle", &EnvConfig::without_render(), None)
        .err()
        .expect("unknown task")
        .to_string();
    assert!(err.contains("valid tasks are"), "{err}");
}

/// `run.action_repeat`: one agent step of `cde_core::step_repeated` with k = 2 steps the physics
/// (one control period each) twice, and lands where two plain steps land.
#[test]
fn action_repeat_two_steps_the_physics_twice() {
    let action = Action::new(vec![1.0, 0.0, -0.5, -1.0]);
    let mut repeated = state_env("microwave");
    let mut plain = state_env("microwave");
    repeated.reset(3).unwrap();
    plain.reset(3).unwrap();
    let step = cde_core::step_repeated(&mut repeated, &action, 2).unwrap();
    assert_eq!(repeated.privileged().step, 2, "two control periods in one agent step");
    plain.step(&action).unwrap();
    let second = plain.step(&action).unwrap();
    assert_eq!(repeated.privileged().tcp_m, plain.privileged().tcp_m);
    assert_eq!(step.obs.ee_pos, second.obs.ee_pos);
    cde_core::step_repeated(&mut repeated, &action, 1).unwrap();
    assert_eq!(repeated.privileged().step, 3, "k = 1 is one plain step");
}
