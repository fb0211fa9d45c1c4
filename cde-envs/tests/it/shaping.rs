//! The dense reward (a pipeline check, never the paper's setting) and the exploration measures:
//! under the dense reward a scripted solve out-earns random actions on every task, each dense
//! step pays what the documented formula says about the measures, and a scripted solve's measures
//! bring the hand to the concept object and the task coordinate to its success threshold.

use cde_core::{Action, Env};
use cde_envs::{EnvConfig, ExplorationMeasures, Shaping, TaskEnv, make_env};

use crate::common::{ALL_TASKS, random_action, rng};

/// A scripted solve brings the tool point this close to the concept object's grasp point (m).
/// Measured nearest approach (seed 1): microwave 1.2 cm and Lift 0.1 cm (grasps), knob 3.9 cm,
/// switch 4.0 cm, cabinet 3.6 cm (pushes, which touch the part beside its grasp point).
const GRASP_DISTANCE_M: f32 = 0.05;

fn env_with(task: &str, shaping: Shaping) -> TaskEnv {
    let cfg = EnvConfig {
        shaping,
        ..EnvConfig::without_render()
    };
    make_env(task, &cfg, None).unwrap()
}

/// `1 - tanh(10 d)`, Lift's documented reaching term.
fn reaching(m: &ExplorationMeasures) -> f32 {
    1.0 - (10.0 * m.object_distance_m).tanh()
}

/// `1 - tanh(2 d)`, the kitchen's documented reaching term.
fn kitchen_reaching(m: &ExplorationMeasures) -> f32 {
    1.0 - (2.0 * m.object_distance_m).tanh()
}

/// One whole episode of the scripted policy in a dense env and, in lockstep with the same
/// actions, a sparse one; checks each dense reward against the formula on the measures. Returns
/// the dense return and how many Lift steps paid the grasp bonus.
fn scripted_dense_episode(task: &str, seed: u64) -> (f32, u32) {
    let mut dense = env_with(task, Shaping::Dense);
    let mut sparse = env_with(task, Shaping::Sparse);
    let mut policy = dense.scripted_policy();
    dense.reset(seed).unwrap();
    sparse.reset(seed).unwrap();
    let (mut total, mut grasp_steps) = (0.0, 0);
    for t in 0..dense.episode_steps() {
        let action = policy.act(&dense.privileged()).unwrap();
        let d = dense.step(&action).unwrap();
        let s = sparse.step(&action).unwrap();
        assert_eq!(
            d.info, s.info,
            "{task} step {t}: shaping changed the physics"
        );
        assert_eq!(dense.measures(), sparse.measures());
        let m = dense.measures();
        if task == "lift" {
            if d.info.success {
                assert_eq!(
                    d.reward, s.reward,
                    "lift step {t}: success pays the sparse reward"
                );
            } else {
                let bonus = 2.25 * d.reward - reaching(&m);
                let grasping = (bonus - 0.25).abs() < 1e-4;
                assert!(
                    grasping || bonus.abs() < 1e-4,
                    "lift step {t}: {} is neither reach nor reach + grasp over 2.25",
                    d.reward
                );
                grasp_steps += u32::from(grasping);
            }
        } else {
            let expected = s.reward + 0.25 * kitchen_reaching(&m) + 0.5 * m.progress;
            assert!(
                (d.reward - expected).abs() < 1e-5,
                "{task} step {t}: dense {} against the formula's {expected}",
                d.reward
            );
        }
        total += d.reward;
        if d.done() {
            break;
        }
    }
    (total, grasp_steps)
}

fn random_dense_return(task: &str, seed: u64) -> f32 {
    let mut env = env_with(task, Shaping::Dense);
    let mut actions = rng(1000 + seed);
    env.reset(seed).unwrap();
    let mut total = 0.0;
    for _ in 0..env.episode_steps() {
        let step = env.step(&random_action(&mut actions)).unwrap();
        total += step.reward;
        if step.done() {
            break;
        }
    }
    total
}

#[test]
fn scripted_solves_earn_more_dense_reward_than_random_actions() {
    for task in ALL_TASKS {
        let (scripted, grasp_steps) = scripted_dense_episode(task, 0);
        let random = random_dense_return(task, 0);
        eprintln!("{task}: dense return scripted {scripted:.2}, random {random:.2}");
        assert!(
            scripted > random,
            "{task}: scripted dense return {scripted} does not beat random actions' {random}"
        );
        if task == "lift" {
            assert!(grasp_steps > 0, "lift: the grasp bonus was never paid");
        }
    }
}

#[test]
fn scripted_solves_reach_the_object_and_the_success_threshold() {
    for task in ALL_TASKS {
        let mut env = env_with(task, Shaping::Sparse);
        let mut policy = env.scripted_policy();
        env.reset(1).unwrap();
        let start = env.measures();
        if task != "lift" {
            assert_eq!(start.progress, 0.0, "{task}: progress at reset");
        }
        let (mut nearest, mut progress_at_success) = (start.object_distance_m, None);
        for _ in 0..env.episode_steps() {
            let step = env.step(&policy.act(&env.privileged()).unwrap()).unwrap();
            let m = env.measures();
            assert!(
                (0.0..=1.0).contains(&m.progress),
                "{task}: progress {}",
                m.progress
            );
            let s = env.privileged();
            assert_eq!(m.object_distance_m, (s.grasp_point_m - s.tcp_m).length());
            nearest = nearest.min(m.object_distance_m);
            if step.info.success {
                progress_at_success = Some(m.progress);
                break;
            }
            assert!(
                m.progress < 1.0 || task == "microwave",
                "{task}: progress 1 without success"
            );
        }
        eprintln!(
            "{task}: distance at reset {:.3} m, nearest {nearest:.3} m",
            start.object_distance_m
        );
        assert!(
            nearest < GRASP_DISTANCE_M,
            "{task}: the hand came no closer than {nearest} m"
        );
        assert_eq!(
            progress_at_success,
            Some(1.0),
            "{task}: progress at the first success"
        );
    }
}

#[test]
fn dense_shaping_reads_from_toml() {
    let cfg: EnvConfig =
        toml::from_str("shaping = \"dense\"\nreward = \"once\"\nrender = false").unwrap();
    assert_eq!(cfg.shaping, Shaping::Dense);
    let err = toml::from_str::<EnvConfig>("shaping = \"staged\"")
        .unwrap_err()
        .to_string();
    assert!(err.contains("`sparse` or `dense`"), "{err}");
    // A dense env pays its shaping terms before any success.
    let mut env = make_env("switch", &cfg, None).unwrap();
    env.reset(0).unwrap();
    let step = env.step(&Action::new(vec![0.0; 4])).unwrap();
    assert!(!step.info.success);
    let m = env.measures();
    assert!((step.reward - (0.25 * kitchen_reaching(&m) + 0.5 * m.progress)).abs() < 1e-6);
    assert!(step.reward > 0.0);
}
