//! Every variant builds, acts and updates, at a small size and at the paper's full size.

use cde_agents::{Agent, AgentConfig, DeviceKind, Error, Method, burn_device, names};

use crate::common::{random_batch, random_observation, small_config};

const DRQV2_METRICS: [&str; 10] = [
    names::CRITIC_LOSS,
    names::CRITIC_Q1,
    names::CRITIC_Q2,
    names::CRITIC_TARGET_Q,
    names::ACTOR_LOSS,
    names::ACTOR_LOGPROB,
    names::ACTOR_ENT,
    names::ACTOR_MEAN_SATURATED,
    names::ACTOR_MEAN_ABS,
    names::BATCH_REWARD,
];

/// The metrics a method must report besides DrQ-v2's.
fn method_metrics(method: Method) -> Vec<&'static str> {
    let c = method.components();
    let mut out = Vec::new();
    if c.positive_embedding {
        out.extend([names::CDE_RECONS_LOSS, names::CDE_TOTAL_LOSS, names::CDE_VISIBLE_FRACTION]);
    }
    if c.reconstruction_reward {
        out.push("cde/reconstruction_reward");
    }
    if c.pixel_reward {
        out.push("pixel/reward");
    }
    if c.drnd {
        out.extend(["drnd/bonus", "drnd/reward", "drnd/predictor_loss"]);
    }
    if c.reconstruction_reward || c.pixel_reward || c.drnd {
        out.push(names::INTRINSIC_REWARD);
    }
    out
}

fn exercise(config: AgentConfig, batch_size: usize) {
    let method = config.method;
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut agent = Agent::new(config.clone(), &device, 3).unwrap();
    let (obs, masks) = random_observation(&config, 1);
    let a = config.action_dim;

    // Training-time acting gets the given masks; evaluation needs them only for RGBM.
    let action = agent.act(&obs, Some(&masks), None, 10_000, false).unwrap();
    assert_eq!(action.len(), a, "{method}");
    assert!(action.iter().all(|x| x.abs() < 1.0), "{method}: {action:?}");
    let eval_masks = method.components().mask_input.then_some(&masks[..]);
    let mean = agent.act(&obs, eval_masks, None, 10_000, true).unwrap();
    assert_eq!(mean.len(), a);
    let mut two = obs.clone();
    two.extend_from_slice(&obs);
    let mut two_masks = masks.clone();
    two_masks.extend_from_slice(&masks);
    let batched = agent.act_batch(&two, eval_masks.map(|_| &two_masks[..]), None, 2, 10_000, true).unwrap();
    assert_eq!(batched.len(), 2 * a);
    for (x, y) in batched[..a].iter().zip(&mean) {
        assert!((x - y).abs() < 1e-5, "{method}: batched and single acting differ: {batched:?} vs {mean:?}");
    }

    let metrics = agent.update(&random_batch(&config, batch_size, 2), 10_000).unwrap();
    for name in DRQV2_METRICS.into_iter().chain(method_metrics(method)) {
        let value = metrics.get(name).unwrap_or_else(|| panic!("{method}: no `{name}` in {metrics:?}"));
        assert!(value.is_finite(), "{method}: {name} = {value}");
    }
    // A fresh actor's mean is small (orthogonal init), far from the action box's corners.
    let (saturated, mean_abs) = (metrics.get(names::ACTOR_MEAN_SATURATED).unwrap(), metrics.get(names::ACTOR_MEAN_ABS).unwrap());
    assert!(saturated == 0.0 && (0.0..0.9).contains(&mean_abs), "{method}: saturated {saturated}, mean |a| {mean_abs}");
    if method.components().positive_embedding {
        let masks = agent.predicted_masks(&two, 2).unwrap();
        assert_eq!((masks.len(), masks[0].len()), (2, config.num_concepts));
        assert_eq!((masks[0][0].width() as usize, masks[0][0].height() as usize), (config.image_size, config.image_size));
        let probabilities = agent.predicted_mask_probabilities(&obs, 1).unwrap();
        assert_eq!(probabilities.len(), config.num_concepts * config.image_size * config.image_size);
    } else {
        assert!(matches!(agent.predicted_masks(&obs, 1), Err(Error::NoConceptHead { .. })));
    }
}

#[test]
fn every_variant_at_small_size() {
    for method in Method::ALL {
        exercise(small_config(method), 4);
    }
}

#[test]
fn concept_options_and_two_concepts() {
    use cde_agents::{ConceptHeadKind, ConceptInput, GateSource, RewardFrame};
    let mut config = small_config(Method::CdeRow1);
    config.num_concepts = 2;
    config.cde.head = ConceptHeadKind::Cem;
    config.cde.input = ConceptInput::TrunkAndConcept;
    config.cde.gate_source_train = GateSource::Predicted;
    config.cde.reward_frame = RewardFrame::NextObs;
    config.pixel_reward.frame = RewardFrame::Obs;
    exercise(config, 3);
}

/// The paper's sizes: 84x84 frames, 3 stacked, 32 filters (repr 39200), feature_dim 50; the
/// heads stay at the default 1024 for RGB and are narrowed for the others to keep CI fast (the
/// head width does not interact with the variant).
#[test]
fn full_size_variants() {
    for method in [Method::Rgb, Method::Rgbm, Method::Cde, Method::RgbmDrnd] {
        let mut config = AgentConfig::for_method(method);
        config.num_expl_steps = 0;
        if method != Method::Rgb {
            config.hidden_dim = 64;
            config.drnd.output_dim = 64;
        }
        assert_eq!(config.repr_dim(), 39200);
        exercise(config, 2);
    }
}

#[test]
fn bad_inputs_are_errors_that_say_why() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let config = small_config(Method::Cde);
    let mut agent = Agent::new(config.clone(), &device, 0).unwrap();
    let (obs, masks) = random_observation(&config, 0);

    let err = agent.act(&obs[1..], Some(&masks), None, 0, false).unwrap_err().to_string();
    assert!(err.contains("observation") && err.contains("bytes"), "{err}");
    let err = agent.act(&obs, None, None, 10_000, false).unwrap_err().to_string();
    assert!(err.contains("gate_source_train"), "{err}");
    assert!(agent.act(&obs, None, None, 10_000, true).is_ok(), "deployment needs no masks");

    let mut batch = random_batch(&config, 2, 0);
    batch.frame_stack = 3;
    let err = agent.update(&batch, 0).unwrap_err().to_string();
    assert!(err.contains("frame_stack"), "{err}");
    let mut batch = random_batch(&config, 2, 0);
    batch.reward.pop();
    let err = agent.update(&batch, 0).unwrap_err().to_string();
    assert!(err.contains("batch.reward"), "{err}");

    let rgbm = small_config(Method::Rgbm);
    let mut agent = Agent::new(rgbm, &device, 0).unwrap();
    let err = agent.act(&obs, None, None, 10_000, true).unwrap_err();
    assert!(matches!(err, Error::MasksRequired { .. }), "{err}");

    let mut bad = small_config(Method::Cde);
    bad.cde.mask_threshold = 1.5;
    let err = Agent::new(bad, &device, 0).unwrap_err().to_string();
    assert!(err.contains("cde.mask_threshold"), "{err}");
}

#[test]
fn uniform_exploration_then_the_policy() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let config = AgentConfig { num_expl_steps: 100, ..small_config(Method::Rgb) };
    let mut agent = Agent::new(config.clone(), &device, 0).unwrap();
    let (obs, _) = random_observation(&config, 0);
    // Uniform actions fill [-1, 1); the policy's mean under eval stays the same at every step.
    let early: Vec<f32> = (0..50).flat_map(|_| agent.act(&obs, None, None, 5, false).unwrap()).collect();
    assert!(early.iter().any(|x| *x > 0.5) && early.iter().any(|x| *x < -0.5));
    assert_eq!(agent.act(&obs, None, None, 5, true).unwrap(), agent.act(&obs, None, None, 500, true).unwrap());
    assert!(agent.should_update(4) && !agent.should_update(5));
}

/// `actor_ent` is the entropy of the Normal DrQ-v2's `TruncatedNormal` inherits, summed over the
/// action's dimensions: `A * (1/2 + ln(2 pi)/2 + ln std)`, std from the schedule at that step.
#[test]
fn actor_entropy_is_the_normals_at_the_scheduled_std() {
    let config = small_config(Method::Rgb);
    let mut agent = Agent::new(config.clone(), &burn_device(DeviceKind::Flex).unwrap(), 3).unwrap();
    for step in [0, 50_000] {
        let metrics = agent.update(&random_batch(&config, 4, step), step).unwrap();
        let std = config.stddev(step).unwrap();
        let expected = config.action_dim as f64 * (0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln() + std.ln());
        let entropy = metrics.get(names::ACTOR_ENT).unwrap();
        assert!((entropy - expected).abs() < 1e-5 * expected.abs().max(1.0), "step {step}: {entropy} vs {expected}");
        // A log-density of actions drawn around the mean: finite, and below the density's peak.
        let log_prob = metrics.get(names::ACTOR_LOGPROB).unwrap();
        let peak = -(config.action_dim as f64) * (0.5 * (2.0 * std::f64::consts::PI).ln() + std.ln());
        assert!(log_prob.is_finite() && log_prob <= peak + 1e-5, "step {step}: {log_prob} vs peak {peak}");
    }
}
