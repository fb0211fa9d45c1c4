//! The wrist camera: the task object is visible (mask >= 20 px) at some frame of every scripted
//! solve, and invisible on some frames of a random rollout (the partial observability CDE's c-/c+
//! exist for).

use cde_core::Env;
use cde_envs::scripted_policy;

use cde_envs::object_ids;

use crate::common::{ALL_TASKS, random_action, renderer, rendering_env, rng};

/// The visibility threshold of the paper's gate p (pixels).
const VISIBLE_PX: u32 = 20;

#[test]
fn the_task_object_is_seen_during_every_scripted_solve() {
    for task in ALL_TASKS {
        let mut env = rendering_env(task);
        let mut policy = scripted_policy(task).unwrap();
        let obs = env.reset(3).unwrap();
        assert_eq!(
            (obs.rgb.width(), obs.rgb.height(), obs.rgb.channels()),
            (84, 84, 3)
        );
        assert_eq!(obs.masks.len(), 1);
        let mut best = obs.masks[0].count();
        let mut solved = false;
        for _ in 0..env.episode_steps() {
            let step = env.step(&policy.act(&env.privileged()).unwrap()).unwrap();
            best = best.max(step.obs.masks[0].count());
            solved |= step.info.success;
            if solved && best >= VISIBLE_PX {
                break;
            }
        }
        assert!(solved, "{task}: scripted solve failed while rendering");
        assert!(
            best >= VISIBLE_PX,
            "{task}: the task object never covered {VISIBLE_PX} px (best {best})"
        );
    }
}

#[test]
fn random_rollouts_lose_sight_of_the_task_object() {
    for task in ALL_TASKS {
        let mut env = rendering_env(task);
        let mut actions = rng(31);
        let (mut hidden, mut frames) = (0, 0);
        // Three episodes: a single random walk can stay in front of a large object.
        for seed in 0..3 {
            env.reset(seed).unwrap();
            for _ in 0..env.episode_steps() {
                let step = env.step(&random_action(&mut actions)).unwrap();
                frames += 1;
                if step.obs.masks[0].count() < VISIBLE_PX {
                    hidden += 1;
                }
            }
        }
        eprintln!("{task}: task object hidden on {hidden} of {frames} random-rollout frames");
        assert!(
            hidden > 0,
            "{task}: the object stayed visible on all {frames} frames of three random rollouts"
        );
        // The frames carry real pictures, not a blank buffer.
        let obs = env.reset(4).unwrap();
        let bytes = obs.rgb.as_bytes();
        assert!(
            bytes.iter().any(|&b| b != bytes[0]),
            "{task}: a uniform frame"
        );
    }
}

/// In FrankaKitchen-v1 the wrist camera sees the kettle at the start; so does the microwave
/// task's reset frame (hand pitched down 35 degrees).
#[test]
fn the_kettle_is_in_view_at_the_microwave_reset() {
    let mut env = rendering_env("microwave");
    for seed in [0, 3] {
        env.reset(seed).unwrap();
        let frame = renderer().render(&env.scene().unwrap()).unwrap();
        let px = frame.mask_of(&[object_ids::KETTLE]).count();
        eprintln!("microwave reset seed {seed}: kettle covers {px} px of 84x84");
        assert!(px >= VISIBLE_PX, "seed {seed}: the kettle covers {px} px at reset");
    }
}
