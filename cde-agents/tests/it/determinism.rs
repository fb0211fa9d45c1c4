//! A seed fixes a run on the CPU, and the critic learns a fixed batch.

use cde_agents::{Agent, AgentConfig, DeviceKind, Method, Metrics, burn_device, names};

use crate::common::{random_batch, small_config};

fn run(config: &AgentConfig, seed: u64, updates: u64) -> Vec<Metrics> {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut agent = Agent::new(config.clone(), &device, seed).unwrap();
    (0..updates).map(|i| agent.update(&random_batch(config, 8, i), 50 + i).unwrap()).collect()
}

#[test]
fn same_seed_same_losses() {
    for method in [Method::Cde, Method::RgbmDrnd] {
        let config = small_config(method);
        let first = run(&config, 4, 5);
        let second = run(&config, 4, 5);
        assert_eq!(first, second, "{method}: two runs with one seed differ");
        let other = run(&config, 5, 5);
        assert_ne!(first, other, "{method}: the seed changes nothing");
    }
}

#[test]
fn repeated_updates_on_a_fixed_batch_drive_the_critic_loss_down() {
    for method in [Method::Rgb, Method::Cde] {
        let config = AgentConfig { lr: 1e-3, ..small_config(method) };
        let device = burn_device(DeviceKind::Flex).unwrap();
        let mut agent = Agent::new(config.clone(), &device, 1).unwrap();
        let batch = random_batch(&config, 16, 0);
        let losses: Vec<f64> =
            (0..80).map(|i| agent.update(&batch, 10_000 + i).unwrap().get(names::CRITIC_LOSS).unwrap()).collect();
        let early = losses[..5].iter().sum::<f64>() / 5.0;
        let late = losses[losses.len() - 5..].iter().sum::<f64>() / 5.0;
        assert!(late < 0.3 * early, "{method}: critic loss {early:.4} -> {late:.4}");
        if method == Method::Cde {
            let recon: Vec<f64> = (0..20).map(|i| agent.update(&batch, 20_000 + i).unwrap().get(names::CDE_RECONS_LOSS).unwrap()).collect();
            assert!(recon[19] < recon[0], "reconstruction loss does not fall: {recon:?}");
        }
    }
}

#[test]
fn intrinsic_rewards_stay_in_range() {
    let mut config = small_config(Method::Cde);
    config.cde.gamma = 0.3;
    // With update-time rewards the batch's reconstruction reward is the whole intrinsic reward
    // (collect-time ones arrive through the batch: tests/it/collection.rs).
    config.intrinsic_timing = cde_agents::IntrinsicTiming::Update;
    for metrics in run(&config, 2, 3) {
        let reward = metrics.get("cde/reconstruction_reward").unwrap();
        assert!((0.0..=0.3).contains(&reward), "{reward}");
        assert_eq!(metrics.get(names::INTRINSIC_REWARD), Some(reward));
    }
    let mut config = small_config(Method::Rgbm);
    config.pixel_reward.coef = 2.0;
    for metrics in run(&config, 2, 2) {
        let reward = metrics.get("pixel/reward").unwrap();
        assert!((0.0..=2.0).contains(&reward), "{reward}");
    }
}
