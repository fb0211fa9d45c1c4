//! Intrinsic rewards at collection time (the paper's Algorithm 1, lines 4-8): computed from the
//! new observation o_{t+1} with the current networks, reused by the action on o_{t+1}, and added
//! once to the TD target through the replay's n-step sum.

use cde_agents::{Agent, AgentConfig, BeforeFirstUpdate, DeviceKind, IntrinsicTiming, Method, burn_device, names};

use crate::common::{random_batch, random_observation, small_config};

fn device() -> cde_agents::burn::tensor::Device {
    burn_device(DeviceKind::Flex).unwrap()
}

/// A CDE agent after a few updates, so its decoder predicts something other than its init.
fn trained_cde() -> Agent {
    let config = small_config(Method::Cde);
    let mut agent = Agent::new(config.clone(), &device(), 3).unwrap();
    for i in 0..3 {
        agent.update(&random_batch(&config, 4, i), 100 + i).unwrap();
    }
    agent
}

/// Mean over pixels of the binary cross-entropy of probabilities `p` against 0/1 `m`, in f64.
fn bce(p: &[f32], m: &[u8]) -> f64 {
    let eps = 1e-12;
    let total: f64 = p
        .iter()
        .zip(m)
        .map(|(&p, &m)| {
            let p = f64::from(p).clamp(eps, 1.0 - eps);
            if m != 0 { -p.ln() } else { -(1.0 - p).ln() }
        })
        .sum();
    total / p.len() as f64
}

#[test]
fn cde_reward_is_gamma_times_the_clipped_bce_of_the_new_observation() {
    let mut agent = trained_cde();
    let config = agent.config().clone();
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    let saved = Agent::load(dir.path(), &device()).unwrap();
    let plane = config.image_size * config.image_size;
    let k = config.frame_stack;
    for seed in 0..4 {
        let (obs, masks) = random_observation(&config, seed);
        let reward = agent.collection_rewards(&obs, Some(&masks), 1, 5_000).unwrap();
        // Independently: the saved agent's predicted probabilities against the newest frame's
        // given mask, through the formula of the paper's Algorithm 1.
        let probabilities = saved.predicted_mask_probabilities(&obs, 1).unwrap();
        let target = &masks[(k - 1) * plane..k * plane];
        let expected = config.cde.gamma * bce(&probabilities, target).clamp(0.0, 1.0);
        assert_eq!(reward.len(), 1);
        assert!((f64::from(reward[0]) - expected).abs() < 1e-4, "seed {seed}: {} vs {expected}", reward[0]);
        assert!(reward[0] > 0.0);
    }
    // Two observations at once give each one's own reward.
    let (a, ma) = random_observation(&config, 0);
    let (b, mb) = random_observation(&config, 1);
    let both = agent.collection_rewards(&[a.clone(), b.clone()].concat(), Some(&[ma.clone(), mb.clone()].concat()), 2, 5_000).unwrap();
    let one = |o: &[u8], m: &[u8], agent: &mut Agent| agent.collection_rewards(o, Some(m), 1, 5_000).unwrap()[0];
    assert!((both[0] - one(&a, &ma, &mut agent)).abs() < 1e-5 && (both[1] - one(&b, &mb, &mut agent)).abs() < 1e-5);
    // The BCE target is the given mask: without one it is an error naming the fix.
    let err = agent.collection_rewards(&a, None, 1, 5_000).unwrap_err().to_string();
    assert!(err.contains("intrinsic_timing"), "{err}");
}

#[test]
fn acting_after_the_reward_reuses_nothing_stale() {
    let mut agent = trained_cde();
    let mut fresh = {
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        Agent::load(dir.path(), &device()).unwrap()
    };
    let config = agent.config().clone();
    let (obs, masks) = random_observation(&config, 7);
    let (other, other_masks) = random_observation(&config, 8);
    agent.collection_rewards(&obs, Some(&masks), 1, 5_000).unwrap();
    // Acting on the observation just rewarded reuses its encoder pass: the same action as an
    // agent that never computed the reward; a different observation is encoded anew.
    assert_eq!(agent.act(&obs, Some(&masks), None, 5_000, true).unwrap(), fresh.act(&obs, Some(&masks), None, 5_000, true).unwrap());
    assert_eq!(
        agent.act(&other, Some(&other_masks), None, 5_000, true).unwrap(),
        fresh.act(&other, Some(&other_masks), None, 5_000, true).unwrap()
    );
    // After an update the networks changed: the kept pass must not be used.
    agent.collection_rewards(&obs, Some(&masks), 1, 5_000).unwrap();
    let batch = random_batch(&config, 4, 42);
    agent.update(&batch, 6_000).unwrap();
    fresh.update(&batch, 6_000).unwrap();
    assert_eq!(agent.act(&obs, Some(&masks), None, 6_000, true).unwrap(), fresh.act(&obs, Some(&masks), None, 6_000, true).unwrap());
}

#[test]
fn collected_rewards_enter_the_td_target_once() {
    for method in [Method::Cde, Method::Rgbm, Method::RgbDrnd] {
        let mut config = small_config(method);
        let mut batch = random_batch(&config, 4, 1);
        batch.intrinsic_reward = vec![0.3; 4];
        // collect: the update adds the stored n-step r_int and nothing of its own.
        let mut agent = Agent::new(config.clone(), &device(), 2).unwrap();
        let metrics = agent.update(&batch, 1_000).unwrap();
        let intrinsic = metrics.get(names::INTRINSIC_REWARD).unwrap();
        assert!((intrinsic - 0.3).abs() < 1e-6, "{method}: {intrinsic}");
        // update: the batch's own reward comes on top (stored r_int is 0 in such runs).
        config.intrinsic_timing = IntrinsicTiming::Update;
        let mut agent = Agent::new(config.clone(), &device(), 2).unwrap();
        let metrics = agent.update(&batch, 1_000).unwrap();
        let intrinsic = metrics.get(names::INTRINSIC_REWARD).unwrap();
        assert!(intrinsic > 0.3 + 1e-4, "{method}: {intrinsic}");
        // ... and nothing is computed at collection.
        let (obs, masks) = random_observation(&config, 0);
        assert_eq!(agent.collection_rewards(&obs, Some(&masks), 1, 1_000).unwrap(), [0.0]);
    }
    // DrQ-v2 has no intrinsic reward at all.
    let mut rgb = Agent::new(small_config(Method::Rgb), &device(), 0).unwrap();
    let (obs, _) = random_observation(rgb.config(), 0);
    assert_eq!(rgb.collection_rewards(&obs, None, 1, 0).unwrap(), [0.0]);
}

#[test]
fn pixel_and_drnd_rewards_at_collection() {
    // RGBM: k * (given pixels of the newest frame) / (H * W).
    let config = small_config(Method::Rgbm);
    let mut agent = Agent::new(config.clone(), &device(), 0).unwrap();
    let plane = config.image_size * config.image_size;
    let (obs, mut masks) = random_observation(&config, 3);
    masks.fill(0);
    let newest = (config.frame_stack - 1) * plane;
    for pixel in &mut masks[newest..newest + plane / 4] {
        *pixel = 1;
    }
    let reward = agent.collection_rewards(&obs, Some(&masks), 1, 0).unwrap()[0];
    let expected = config.pixel_reward.coef as f32 * (plane / 4) as f32 / plane as f32;
    assert!((reward - expected).abs() < 1e-6, "{reward} vs {expected}");

    // DRND pays nothing until a replay batch has set its normalisation, then a finite bonus.
    let config = small_config(Method::RgbDrnd);
    let mut agent = Agent::new(config.clone(), &device(), 0).unwrap();
    let (obs, _) = random_observation(&config, 1);
    assert_eq!(agent.collection_rewards(&obs, None, 1, 0).unwrap(), [0.0]);
    agent.update(&random_batch(&config, 8, 0), 100).unwrap();
    let reward = agent.collection_rewards(&obs, None, 1, 101).unwrap()[0];
    assert!(reward.is_finite() && reward > 0.0, "{reward}");
}

/// `intrinsic_before_first_update = zero` stores 0 until the first update and changes nothing
/// else: the same seed with `paid` computes the same rewards (CDE's untrained decoder pays
/// 0.5·ln 2 on an empty mask), and after one identical update both agree bit for bit, for every
/// method that rewards at collection.
#[test]
fn the_seed_phase_option_changes_only_the_rewards_before_the_first_update() {
    for method in [Method::Cde, Method::Rgbm, Method::RgbmDrnd] {
        let mut agents: Vec<Agent> = [BeforeFirstUpdate::Paid, BeforeFirstUpdate::Zero]
            .into_iter()
            .map(|option| {
                let config = AgentConfig { intrinsic_before_first_update: option, ..small_config(method) };
                Agent::new(config, &device(), 7).unwrap()
            })
            .collect();
        let config = agents[0].config().clone();
        let (obs, masks) = random_observation(&config, 11);
        let masks = method.uses_masks().then_some(masks);
        let before: Vec<f32> =
            agents.iter_mut().map(|agent| agent.collection_rewards(&obs, masks.as_deref(), 1, 0).unwrap()[0]).collect();
        assert_eq!(before[1], 0.0, "{method}: zero before the first update");
        if method == Method::Cde {
            assert!(before[0] > 0.0, "{method}: the untrained decoder pays before the first update: {before:?}");
        }
        let batch = random_batch(&config, 4, 5);
        for agent in &mut agents {
            agent.update(&batch, 100).unwrap();
        }
        let after: Vec<f32> =
            agents.iter_mut().map(|agent| agent.collection_rewards(&obs, masks.as_deref(), 1, 101).unwrap()[0]).collect();
        assert_eq!(after[0].to_bits(), after[1].to_bits(), "{method}: identical once updates start: {after:?}");
        assert!(after[0].is_finite());
    }
}
