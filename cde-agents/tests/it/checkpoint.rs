//! Checkpoints: a round trip gives the same actions and the same training; damaged or mismatched
//! files are errors that name the file and the problem.

use cde_agents::{Agent, DeviceKind, Error, MANIFEST_FILE, Method, TENSORS_FILE, burn_device};

use crate::common::{random_batch, random_observation, small_config};

fn trained(method: Method, updates: u64) -> Agent {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let config = small_config(method);
    let mut agent = Agent::new(config.clone(), &device, 11).unwrap();
    for i in 0..updates {
        agent.update(&random_batch(&config, 4, i), 100 + i).unwrap();
    }
    agent
}

#[test]
fn round_trip_gives_identical_actions_and_training() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    for method in [Method::Cde, Method::RgbmDrnd, Method::CdeRow3] {
        let mut agent = trained(method, 3);
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        let mut loaded = Agent::load(dir.path(), &device).unwrap();
        assert_eq!(loaded.num_updates(), 3);
        assert_eq!(loaded.config(), agent.config());
        let config = agent.config().clone();
        for seed in 0..3 {
            let (obs, masks) = random_observation(&config, seed);
            let masks = Some(&masks[..]);
            assert_eq!(agent.act(&obs, masks, None, 1_000, true).unwrap(), loaded.act(&obs, masks, None, 1_000, true).unwrap(), "{method}");
            // Sampled actions use the restored noise stream.
            assert_eq!(agent.act(&obs, masks, None, 1_000, false).unwrap(), loaded.act(&obs, masks, None, 1_000, false).unwrap(), "{method}");
        }
        // Resumed training follows the original exactly (optimizer moments, target, rng, DRND).
        let batch = random_batch(&config, 4, 99);
        assert_eq!(agent.update(&batch, 200).unwrap(), loaded.update(&batch, 200).unwrap(), "{method}");
    }
}

#[test]
fn deployment_loads_and_acts_without_masks() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let agent = trained(Method::Cde, 2);
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    let mut policy = Agent::load(dir.path(), &device).unwrap();
    let (obs, _) = random_observation(agent.config(), 5);
    let action = policy.act(&obs, None, None, 0, true).unwrap();
    assert_eq!(action.len(), agent.config().action_dim);
}

#[test]
fn damaged_or_mismatched_files_are_named() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let agent = trained(Method::Cde, 1);
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    let tensors = dir.path().join(TENSORS_FILE);
    let manifest = dir.path().join(MANIFEST_FILE);
    let pristine_tensors = std::fs::read(&tensors).unwrap();
    let pristine_manifest = std::fs::read_to_string(&manifest).unwrap();

    // A flipped byte in the tensor file.
    let mut bytes = pristine_tensors.clone();
    let at = bytes.len() - 100;
    bytes[at] ^= 1;
    std::fs::write(&tensors, &bytes).unwrap();
    let err = Agent::load(dir.path(), &device).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, Error::Checkpoint { .. }) && text.contains(TENSORS_FILE) && text.contains("corrupt"), "{text}");

    // A truncated tensor file.
    std::fs::write(&tensors, &pristine_tensors[..pristine_tensors.len() / 2]).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(TENSORS_FILE), "{text}");

    // A tensor file from another checkpoint.
    let other = trained(Method::Cde, 2);
    let other_dir = tempfile::tempdir().unwrap();
    other.save(other_dir.path()).unwrap();
    std::fs::copy(other_dir.path().join(TENSORS_FILE), &tensors).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains("does not belong"), "{text}");

    // A manifest whose config no longer matches the tensors.
    std::fs::write(&tensors, &pristine_tensors).unwrap();
    let edited = pristine_manifest.replace("\"hidden_dim\": 16", "\"hidden_dim\": 32");
    assert_ne!(edited, pristine_manifest);
    std::fs::write(&manifest, edited).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(TENSORS_FILE) && text.contains("shape"), "{text}");

    // An unparseable manifest, and no checkpoint at all.
    std::fs::write(&manifest, "{ not json").unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("not a valid manifest"), "{text}");
    let text = Agent::load(dir.path().join("missing"), &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("checkpoint directory"), "{text}");

    // Saving again over a checkpoint replaces it.
    std::fs::write(&manifest, &pristine_manifest).unwrap();
    agent.save(dir.path()).unwrap();
    assert!(Agent::load(dir.path(), &device).is_ok());
}
