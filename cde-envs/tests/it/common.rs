//! Shared helpers: one renderer per test binary, episode runners.

use std::sync::{Arc, OnceLock};

use cde_core::{Action, Env};
use cde_envs::{EnvConfig, TaskEnv, make_env, scripted_policy};
use cde_render::{Renderer, RendererBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const KITCHEN_TASKS: [&str; 4] = ["microwave", "knob", "switch", "cabinet"];
pub const ALL_TASKS: [&str; 5] = ["microwave", "knob", "switch", "cabinet", "lift"];

/// The process's renderer (lavapipe in CI). Render tests never skip: a missing adapter fails them.
pub fn renderer() -> Arc<Renderer> {
    static RENDERER: OnceLock<Arc<Renderer>> = OnceLock::new();
    RENDERER
        .get_or_init(|| {
            Arc::new(
                RendererBuilder::new()
                    .size(84, 84)
                    .max_batch(32)
                    .build()
                    .expect("a graphics adapter (lavapipe in CI)"),
            )
        })
        .clone()
}

pub fn state_env(task: &str) -> TaskEnv {
    make_env(task, &EnvConfig::without_render(), None).unwrap()
}

pub fn rendering_env(task: &str) -> TaskEnv {
    make_env(task, &EnvConfig::default(), Some(renderer())).unwrap()
}

/// Runs the scripted policy from `seed`; returns whether the episode succeeded and the step of
/// the first success. Stops `extra_steps` after the first success.
pub fn scripted_episode(env: &mut TaskEnv, task: &str, seed: u64, extra_steps: u32) -> (bool, u32) {
    let mut policy = scripted_policy(task).unwrap();
    env.reset(seed).unwrap();
    policy.reset();
    let mut first = None;
    for t in 0..env.episode_steps() {
        let action = policy.act(&env.privileged()).unwrap();
        let step = env.step(&action).unwrap();
        assert!(
            !step.info.physics_blowup,
            "{task} seed {seed}: physics blew up at step {t}"
        );
        if step.info.success && first.is_none() {
            first = Some(t);
        }
        if let Some(f) = first
            && t >= f + extra_steps
        {
            break;
        }
        if step.done() {
            break;
        }
    }
    (first.is_some(), first.unwrap_or(u32::MAX))
}

/// Uniform random actions in `[-1, 1]^4`.
pub fn random_action(rng: &mut ChaCha8Rng) -> Action {
    Action::new((0..4).map(|_| rng.random_range(-1.0f32..=1.0)).collect())
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}
