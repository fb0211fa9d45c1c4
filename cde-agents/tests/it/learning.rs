//! Learning: on the dot task, DrQ-v2 and CDE clearly beat a random policy within a CI-sized
//! budget, through the same config fields users have (a 32x32 frame, 16 filters, narrow heads,
//! batch 64), with cde-core's replay buffer (n-step 3, random shift) in between.

use cde_agents::{Agent, AgentConfig, DeviceKind, Method, burn_device};
use cde_core::{FrameRecord, Image, Mask, ReplayBuffer, ReplaySpec, hwc_to_chw};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dot_env::DotEnv;

const SIZE: usize = 32;
const HORIZON: u32 = 25;
const TRAIN_STEPS: u64 = 3000;
const SEED_STEPS: u64 = 500;
const EVAL_EPISODES: u64 = 10;

fn config(method: Method) -> AgentConfig {
    let mut config = AgentConfig {
        method,
        image_size: SIZE,
        frame_stack: 1,
        num_concepts: 1,
        action_dim: DotEnv::ACTION_DIM,
        num_filters: 16,
        feature_dim: 32,
        hidden_dim: 128,
        lr: 1e-3,
        num_expl_steps: SEED_STEPS,
        stddev_schedule: "linear(0.5,0.1,2500)".to_owned(),
        ..AgentConfig::default()
    };
    config.cde.embedding_dim = 32;
    config.cde.eps = 10;
    config.cde.gamma = 0.1;
    config
}

fn chw(frame: &Image) -> Vec<u8> {
    let mut out = vec![0u8; 3 * SIZE * SIZE];
    hwc_to_chw(frame, &mut out);
    out
}

/// Mean return of `episodes` episodes of `policy` (frame, mask -> action).
fn evaluate(seed: u64, mut policy: impl FnMut(&[u8], &[u8]) -> Vec<f32>) -> f64 {
    let mut env = DotEnv::new(SIZE, HORIZON, seed);
    let mut total = 0.0;
    for _ in 0..EVAL_EPISODES {
        let (mut frame, mut mask) = env.reset();
        loop {
            let action = policy(&chw(&frame), &mask.to_bytes());
            let step = env.step(&action);
            total += f64::from(step.reward);
            (frame, mask) = (step.frame, step.mask);
            if step.done {
                break;
            }
        }
    }
    total / EVAL_EPISODES as f64
}

/// Trains `method` for [`TRAIN_STEPS`] env steps.
fn train(method: Method, seed: u64) -> Agent {
    let config = config(method);
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut agent = Agent::new(config.clone(), &device, seed).unwrap();
    let spec = ReplaySpec {
        height: SIZE as u32,
        width: SIZE as u32,
        num_concepts: 1,
        action_dim: DotEnv::ACTION_DIM,
        frame_stack: 1,
        nstep: 3,
        discount: 0.9,
        capacity_transitions: 100_000,
    };
    let mut replay = ReplayBuffer::new(spec).unwrap();
    let mut sample_rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let mut env = DotEnv::new(SIZE, HORIZON, seed + 2);
    let (mut frame, mut mask): (Image, Mask) = env.reset();
    let mut episode = replay.start_episode(FrameRecord::new(&frame, std::slice::from_ref(&mask), [0.0; 3])).unwrap();
    for step in 0..TRAIN_STEPS {
        let action = agent.act(&chw(&frame), Some(&mask.to_bytes()), None, step, false).unwrap();
        if step >= SEED_STEPS && agent.should_update(step) {
            let batch = replay.sample(64, true, &mut sample_rng).unwrap();
            agent.update(&batch, step).unwrap();
        }
        let next = env.step(&action);
        // Algorithm 1: the intrinsic reward of this transition, from the new observation.
        let intrinsic = agent.collection_rewards(&chw(&next.frame), Some(&next.mask.to_bytes()), 1, step).unwrap()[0];
        let record = FrameRecord::new(&next.frame, std::slice::from_ref(&next.mask), [0.0; 3]);
        episode.push_with_intrinsic(&action, next.reward, intrinsic, false, record).unwrap();
        (frame, mask) = (next.frame, next.mask);
        if next.done {
            replay.finish_episode(episode).unwrap();
            (frame, mask) = env.reset();
            episode = replay.start_episode(FrameRecord::new(&frame, std::slice::from_ref(&mask), [0.0; 3])).unwrap();
        }
    }
    agent
}

/// Mean IoU of the agent's predicted target masks with the true ones over fresh frames.
fn mask_iou(agent: &Agent, seed: u64) -> f64 {
    let mut env = DotEnv::new(SIZE, HORIZON, seed);
    let frames = 20;
    let mut total = 0.0;
    for _ in 0..frames {
        let (frame, mask) = env.reset();
        let predicted = agent.predicted_masks(&chw(&frame), 1).unwrap();
        total += f64::from(predicted[0][0].iou(&mask));
    }
    total / frames as f64
}

fn random_return(seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    evaluate(seed + 3, |_, _| (0..DotEnv::ACTION_DIM).map(|_| rng.random_range(-1.0..1.0)).collect())
}

fn assert_learns(method: Method) {
    // Seeds 8 and 9 pass too (CDE -11.6 / -8.9, DrQ-v2 -9.2 / -15.5 against random -29.4 / -32.0).
    let seed = 7;
    let random = random_return(seed);
    let mut agent = train(method, seed);
    // The deterministic policy; for CDE the gate comes from its own predicted masks, as at
    // deployment (no mask source).
    let learned = evaluate(seed + 3, |obs, _mask| agent.act(obs, None, None, TRAIN_STEPS, true).unwrap());
    println!("{method}: random policy {random:.2}, trained {learned:.2}");
    if method.components().positive_embedding {
        let iou = mask_iou(&agent, seed + 4);
        println!("{method}: predicted target mask IoU {iou:.2}");
        assert!(iou > 0.2, "the concept head did not learn the target's mask: IoU {iou:.2}");
    }
    // Returns are negative distances summed over an episode: "clearly better" is at least 40%
    // closer on average.
    assert!(learned > 0.6 * random, "{method} did not beat random: trained {learned:.2} vs random {random:.2}");
}

#[test]
fn drqv2_beats_random() {
    assert_learns(Method::Rgb);
}

#[test]
fn cde_beats_random() {
    assert_learns(Method::Cde);
}
