//! Checkpoints: a round trip gives the same actions and the same training; damaged or mismatched
//! files are errors that name the file and the problem; Python's safetensors opens the weights.

use std::process::Command;

use cde_agents::{Agent, DeviceKind, Error, MANIFEST_FILE, Method, OPTIMIZER_FILE, WEIGHTS_FILE, burn_device};

use crate::common::{python_with, random_batch, random_observation, small_config};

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
    let tensors = dir.path().join(WEIGHTS_FILE);
    let manifest = dir.path().join(MANIFEST_FILE);
    let pristine_tensors = std::fs::read(&tensors).unwrap();
    let pristine_manifest = std::fs::read_to_string(&manifest).unwrap();

    // A flipped byte in a tensor's data: safetensors cannot see it, the manifest's CRC32C does.
    let mut bytes = pristine_tensors.clone();
    let at = bytes.len() - 100;
    bytes[at] ^= 1;
    std::fs::write(&tensors, &bytes).unwrap();
    let err = Agent::load(dir.path(), &device).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, Error::Checkpoint { .. }) && text.contains(WEIGHTS_FILE) && text.contains("damaged"), "{text}");

    // A truncated tensor file: safetensors' own validation refuses it.
    std::fs::write(&tensors, &pristine_tensors[..pristine_tensors.len() / 2]).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(WEIGHTS_FILE) && text.contains("not a readable safetensors file"), "{text}");

    // A damaged optimizer file is named too.
    let optimizer = dir.path().join(OPTIMIZER_FILE);
    let pristine_optimizer = std::fs::read(&optimizer).unwrap();
    std::fs::write(&tensors, &pristine_tensors).unwrap();
    std::fs::write(&optimizer, &pristine_optimizer[..pristine_optimizer.len() - 1]).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(OPTIMIZER_FILE), "{text}");
    std::fs::write(&optimizer, &pristine_optimizer).unwrap();

    // A tensor file from another checkpoint.
    let other = trained(Method::Cde, 2);
    let other_dir = tempfile::tempdir().unwrap();
    other.save(other_dir.path()).unwrap();
    std::fs::copy(other_dir.path().join(WEIGHTS_FILE), &tensors).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(WEIGHTS_FILE) && text.contains("another checkpoint"), "{text}");

    // A manifest whose config no longer matches the tensors.
    std::fs::write(&tensors, &pristine_tensors).unwrap();
    let edited = pristine_manifest.replace("\"hidden_dim\": 16", "\"hidden_dim\": 32");
    assert_ne!(edited, pristine_manifest);
    std::fs::write(&manifest, edited).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(WEIGHTS_FILE) && text.contains("shape"), "{text}");

    // An unparseable manifest, and no checkpoint at all.
    std::fs::write(&manifest, "{ not json").unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("not a valid manifest"), "{text}");
    let text = Agent::load(dir.path().join("missing"), &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("checkpoint directory"), "{text}");

    // A checkpoint of the format before safetensors: refused, saying what to do.
    std::fs::write(&manifest, pristine_manifest.replace("\"format\": 2", "\"format\": 1")).unwrap();
    let text = Agent::load(dir.path(), &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("format 1") && text.contains("start the run again"), "{text}");

    // Saving again over a checkpoint replaces it.
    std::fs::write(&manifest, &pristine_manifest).unwrap();
    agent.save(dir.path()).unwrap();
    assert!(Agent::load(dir.path(), &device).is_ok());
}

/// What Python's safetensors sees in a checkpoint's weights: every name with its shape and sum.
const LIST_TENSORS: &str = r#"
import json, sys
import numpy as np
from safetensors.numpy import load_file
out = {}
for path in sys.argv[1:]:
    for name, array in load_file(path).items():
        assert array.dtype == np.float32, (name, array.dtype)
        out[name] = [list(array.shape), float(array.astype(np.float64).sum())]
print(json.dumps(out))
"#;

#[test]
fn python_safetensors_opens_the_checkpoint_with_the_module_names() {
    let python = python_with("import safetensors.numpy, numpy", &["safetensors", "numpy"], "venv-safetensors", "the checkpoint's Python check");
    let Some(python) = python else { return };
    for method in [Method::Cde, Method::RgbDrnd] {
        let agent = trained(method, 1);
        let config = agent.config().clone();
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        let output = Command::new(&python)
            .arg("-c")
            .arg(LIST_TENSORS)
            .arg(dir.path().join(WEIGHTS_FILE))
            .output()
            .unwrap();
        assert!(output.status.success(), "python failed:\n{}", String::from_utf8_lossy(&output.stderr));
        let seen: std::collections::BTreeMap<String, (Vec<usize>, f64)> = serde_json::from_slice(&output.stdout).unwrap();

        // The names follow the modules, with Burn's shapes ([in, out] for a Linear weight).
        let (filters, hidden, actions) = (config.num_filters, config.hidden_dim, config.action_dim);
        let mut expected = vec![
            ("encoder.convs.0.weight", vec![filters, config.input_channels(), 3, 3]),
            ("encoder.convs.3.bias", vec![filters]),
            ("actor.policy.layers.2.weight", vec![hidden, actions]),
            ("critic.q1.layers.2.weight", vec![hidden, 1]),
            ("critic_target.q2.layers.2.bias", vec![1]),
        ];
        if method == Method::Cde {
            expected.push(("cde.decoder.deconvs.0.weight", vec![filters, filters, 3, 3]));
        } else {
            expected.push(("actor.trunk.linear.weight", vec![config.repr_dim(), config.feature_dim]));
            expected.push(("critic.trunk.norm.gamma", vec![config.feature_dim]));
        }
        for (name, shape) in expected {
            let Some((got, _)) = seen.get(name) else { panic!("{method}: `{name}` is not among {:?}", seen.keys()) };
            assert_eq!(got, &shape, "{method}: {name}");
        }
        assert!(seen.keys().all(|name| !name.contains('/')), "{method}: {:?}", seen.keys());
        if method == Method::RgbDrnd {
            assert!(seen.keys().any(|name| name.starts_with("drnd.predictor.")), "{:?}", seen.keys());
        }
        // The values are the agent's: the critic and its target start equal, and every tensor
        // Rust wrote is there with the same sum.
        assert_eq!(seen["critic.q1.layers.0.weight"].0, seen["critic_target.q1.layers.0.weight"].0);
        let bytes = std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap();
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(file.len(), seen.len(), "{method}");
        for (name, view) in file.iter() {
            let sum: f64 = view.data().chunks_exact(4).map(|b| f64::from(f32::from_le_bytes(b.try_into().unwrap()))).sum();
            let (shape, python_sum) = &seen[name];
            assert_eq!(shape.as_slice(), view.shape(), "{name}");
            assert!((sum - python_sum).abs() <= 1e-9 * sum.abs().max(1.0), "{name}: {sum} vs {python_sum}");
        }

        // The optimizer file opens too.
        let output = Command::new(&python).arg("-c").arg(LIST_TENSORS).arg(dir.path().join(OPTIMIZER_FILE)).output().unwrap();
        assert!(output.status.success(), "python failed on the optimizer file:\n{}", String::from_utf8_lossy(&output.stderr));
        let moments: std::collections::BTreeMap<String, (Vec<usize>, f64)> = serde_json::from_slice(&output.stdout).unwrap();
        assert!(moments.contains_key("critic_opt.critic.q1.layers.0.weight.exp_avg_sq"), "{:?}", moments.keys());
    }
}
