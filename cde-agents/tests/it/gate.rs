//! The visibility gate p = 1[#pixels >= eps] and its three sources: the given masks, the clean
//! (ground-truth) pixel counts, the decoder's prediction.

use cde_agents::{Agent, DeviceKind, Error, GateSource, Method, burn_device, names};
use cde_core::Batch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{random_batch, random_observation, small_config};

/// A batch whose concept is out of view in every frame (every clean count is 0) while its given
/// masks are i.i.d. flips at q = 0.5, as `noise:0.5` gives: about half of every plane is on.
fn noisy_masks_of_an_invisible_concept(config: &cde_agents::AgentConfig) -> Batch {
    let mut batch = random_batch(config, 8, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for pixel in batch.obs_masks.iter_mut().chain(batch.next_obs_masks.iter_mut()) {
        *pixel = u8::from(rng.random_bool(0.5));
    }
    batch.obs_clean_counts.fill(0);
    batch.next_obs_clean_counts.fill(0);
    batch.with_unshifted_counts()
}

#[test]
fn noisy_masks_hold_the_given_gate_open_and_the_clean_gate_shut() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut config = small_config(Method::Cde);
    let batch = noisy_masks_of_an_invisible_concept(&config);
    let plane = config.image_size * config.image_size;
    let eps = config.cde.eps as usize;
    assert!(batch.last_obs_masks().chunks(plane).all(|m| m.iter().filter(|&&b| b != 0).count() >= eps));

    let mut visible_fraction = |source: GateSource| {
        config.cde.gate_source_train = source;
        let mut agent = Agent::new(config.clone(), &device, 1).unwrap();
        agent.update(&batch, 10_000).unwrap().get(names::CDE_VISIBLE_FRACTION).unwrap()
    };
    assert_eq!(visible_fraction(GateSource::Given), 1.0, "every noisy mask has >= eps pixels: p = 1");
    assert_eq!(visible_fraction(GateSource::Clean), 0.0, "every clean count is 0: p = 0");
}

#[test]
fn acting_with_clean_counts_gates_on_the_ground_truth() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut config = small_config(Method::Cde);
    let (obs, _) = random_observation(&config, 3);
    let plane = config.image_size * config.image_size;
    let noisy: Vec<u8> = (0..config.frame_stack * plane).map(|i| u8::from(i % 2 == 0)).collect();
    let empty = vec![0u8; noisy.len()];

    // The same networks (same seed), gated on the given masks or on the clean counts.
    config.cde.gate_source_eval = GateSource::Given;
    let mut given = Agent::new(config.clone(), &device, 4).unwrap();
    config.cde.gate_source_eval = GateSource::Clean;
    let mut clean = Agent::new(config.clone(), &device, 4).unwrap();
    assert_eq!((given.gate_source(true), clean.gate_source(true)), (Some(GateSource::Given), Some(GateSource::Clean)));

    let open = given.act(&obs, Some(&noisy), None, 10_000, true).unwrap();
    let shut = given.act(&obs, Some(&empty), None, 10_000, true).unwrap();
    assert_ne!(open, shut, "p changes the concept embedding, hence the action");
    assert_eq!(clean.act(&obs, Some(&noisy), Some(&[0]), 10_000, true).unwrap(), shut, "clean count 0: p = 0 despite the noise");
    assert_eq!(clean.act(&obs, None, Some(&[plane as u32]), 10_000, true).unwrap(), open, "the clean gate needs no masks");

    let err = clean.act(&obs, Some(&noisy), None, 10_000, true).unwrap_err();
    assert!(matches!(err, Error::CleanCountsRequired { .. }), "{err}");
    assert!(err.to_string().contains("cde.gate_source_eval"), "{err}");
    let err = clean.act(&obs, None, Some(&[0, 0]), 10_000, true).unwrap_err();
    assert!(err.to_string().contains("clean_counts") && err.to_string().contains("got 2"), "{err}");

    // Updating with the clean gate needs the batch's clean counts.
    config.cde.gate_source_train = GateSource::Clean;
    let mut agent = Agent::new(config.clone(), &device, 4).unwrap();
    let mut batch = random_batch(&config, 4, 0);
    agent.update(&batch, 10_000).unwrap();
    batch.next_obs_clean_counts.clear();
    let err = agent.update(&batch, 10_000).unwrap_err();
    assert!(matches!(err, Error::CleanCountsRequired { .. }), "{err}");
    assert!(err.to_string().contains("cde.gate_source_train"), "{err}");

    let rgb = Agent::new(small_config(Method::Rgb), &device, 0).unwrap();
    assert_eq!(rgb.gate_source(false), None, "no concept head, no gate");
}
