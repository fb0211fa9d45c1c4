//! The wrist camera: the task object is visible (mask >= 20 px) at some frame of every scripted
//! solve, and invisible on some frames of a random rollout (the partial observability CDE's c-/c+
//! exist for).

use cde_core::Env;
use cde_envs::scripted_policy;

use cde_envs::object_ids;

use crate::common::{ALL_TASKS, KITCHEN_TASKS, random_action, renderer, rendering_env, rng};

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
        assert!(
            px >= VISIBLE_PX,
            "seed {seed}: the kettle covers {px} px at reset"
        );
    }
}

/// FrankaKitchen-v1's wrist camera starts below the hood, looking up at the stove: the hood (whose
/// front carries the knobs and the switch), the light block under it and the walls are in view at
/// every kitchen task's reset, the burners at the microwave task's (hand pitched down).
#[test]
fn the_hood_light_block_walls_and_burners_are_in_view_at_the_kitchen_resets() {
    let parts = [
        ("hood", object_ids::STOVE_HOOD),
        ("light block", object_ids::LIGHT_BLOCK),
        ("walls", object_ids::WALLS),
    ];
    for task in KITCHEN_TASKS {
        let mut env = rendering_env(task);
        for seed in [0, 3] {
            env.reset(seed).unwrap();
            let frame = renderer().render(&env.scene().unwrap()).unwrap();
            let mut seen: Vec<(&str, u32)> = parts
                .iter()
                .map(|&(name, id)| (name, frame.mask_of(&[id]).count()))
                .collect();
            if task == "microwave" {
                seen.push(("burners", frame.mask_of(&[object_ids::BURNERS]).count()));
            }
            eprintln!("{task} reset seed {seed}: px of 84x84 {seen:?}");
            for (name, px) in seen {
                assert!(
                    px >= VISIBLE_PX,
                    "{task} seed {seed}: the {name} covers {px} px at reset"
                );
            }
        }
    }
}

/// The sink and the faucet stand right of the stove, out of every scripted solve's view; the
/// wrist camera meets them when random actions turn the hand that way (here in the microwave
/// task's random episodes 1 and 5 of six, each with its own action seed).
#[test]
fn the_sink_and_the_faucet_come_into_view_in_random_microwave_rollouts() {
    let mut env = rendering_env("microwave");
    let (mut sink, mut faucet) = (0u32, 0u32);
    for seed in 0..6 {
        let mut actions = rng(seed);
        env.reset(seed).unwrap();
        for _ in 0..env.episode_steps() {
            let step = env.step(&random_action(&mut actions)).unwrap();
            if step.done() {
                break;
            }
            let frame = renderer().render(&env.scene().unwrap()).unwrap();
            sink = sink.max(frame.mask_of(&[object_ids::SINK]).count());
            faucet = faucet.max(frame.mask_of(&[object_ids::FAUCET]).count());
        }
    }
    eprintln!("six random microwave episodes: sink at most {sink} px, faucet at most {faucet} px");
    assert!(sink >= VISIBLE_PX, "the sink covers at most {sink} px");
    assert!(
        faucet >= VISIBLE_PX,
        "the faucet covers at most {faucet} px"
    );
}
