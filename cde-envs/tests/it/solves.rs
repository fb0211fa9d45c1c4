//! Solvability and sparsity: scripted policies solve each task on at least 19 of 20 seeds; uniform
//! random actions solve each kitchen task on at most 1 of 20 episodes.

use cde_core::Env;

use crate::common::{ALL_TASKS, KITCHEN_TASKS, random_action, rng, scripted_episode, state_env};

fn scripted_successes(task: &str) -> usize {
    let mut env = state_env(task);
    let mut solved = 0;
    let mut failed = Vec::new();
    for seed in 0..20 {
        let (success, _) = scripted_episode(&mut env, task, seed, 0);
        if success {
            solved += 1;
        } else {
            failed.push(seed);
        }
    }
    eprintln!("{task}: scripted policy solved {solved}/20 (failed seeds {failed:?})");
    solved
}

#[test]
fn scripted_policies_solve_every_task() {
    for task in ALL_TASKS {
        let solved = scripted_successes(task);
        assert!(
            solved >= 19,
            "{task}: scripted policy solved only {solved} of 20 seeds"
        );
    }
}

#[test]
fn random_actions_rarely_solve_the_kitchen() {
    for task in KITCHEN_TASKS {
        let mut env = state_env(task);
        let mut actions = rng(1000);
        let mut successes = 0;
        for seed in 0..20 {
            env.reset(seed).unwrap();
            for _ in 0..env.episode_steps() {
                let step = env.step(&random_action(&mut actions)).unwrap();
                if step.info.success {
                    successes += 1;
                    break;
                }
                if step.done() {
                    break;
                }
            }
        }
        eprintln!("{task}: random actions succeeded in {successes} of 20 episodes");
        assert!(
            successes <= 1,
            "{task}: random actions succeeded in {successes} of 20 episodes"
        );
    }
}
