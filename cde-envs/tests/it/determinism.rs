//! Same seed and same actions give the same trajectory, bit for bit; the batch env equals single
//! envs.

use cde_core::{Env, VecEnv};
use cde_envs::{EnvConfig, make_vec_env};

use crate::common::{ALL_TASKS, random_action, renderer, rendering_env, rng, state_env};

#[test]
fn same_seed_and_actions_give_identical_trajectories() {
    for task in ALL_TASKS {
        let run = || {
            let mut env = state_env(task);
            let mut actions = rng(77);
            env.reset(42).unwrap();
            let mut trace = Vec::new();
            for _ in 0..60 {
                let step = env.step(&random_action(&mut actions)).unwrap();
                trace.push((env.privileged(), step.reward, step.obs.ee_pos));
            }
            trace
        };
        let (a, b) = (run(), run());
        assert!(
            a == b,
            "{task}: two runs with the same seed and actions differ"
        );
        // A different seed gives a different start.
        let mut env = state_env(task);
        let s1 = {
            env.reset(1).unwrap();
            env.privileged()
        };
        let s2 = {
            env.reset(2).unwrap();
            env.privileged()
        };
        assert_ne!(
            s1.arm_q_rad, s2.arm_q_rad,
            "{task}: seeds 1 and 2 reset identically"
        );
    }
}

#[test]
fn the_batch_env_equals_single_envs_frame_for_frame() {
    let task = "lift";
    let n = 3;
    let mut batch = make_vec_env(task, &EnvConfig::default(), n, Some(renderer())).unwrap();
    let mut singles: Vec<_> = (0..n).map(|_| rendering_env(task)).collect();
    let seeds = [5, 6, 7];
    let batch_obs = batch.reset(&seeds).unwrap();
    for (i, env) in singles.iter_mut().enumerate() {
        assert_eq!(env.reset(seeds[i]).unwrap(), batch_obs[i]);
    }
    let mut actions = rng(9);
    for _ in 0..10 {
        let step_actions: Vec<_> = (0..n).map(|_| random_action(&mut actions)).collect();
        let batch_steps = batch.step(&step_actions).unwrap();
        for (i, env) in singles.iter_mut().enumerate() {
            assert_eq!(
                env.step(&step_actions[i]).unwrap(),
                batch_steps[i],
                "env {i} differs from its batch twin"
            );
        }
    }
    assert!(
        batch.step(&[random_action(&mut actions)]).is_err(),
        "a wrong number of actions is an error"
    );
}
