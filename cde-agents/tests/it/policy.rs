//! The deployable policy: `Policy` acts as `Agent::act(eval_mode = true)` does on the same
//! checkpoint, bit for bit; the ONNX export (scripts/export_onnx.py, run with onnxruntime) and the
//! PyTorch rebuild (scripts/torch_policy.py, where torch is installed) agree with it to float32
//! round-off.

use std::path::{Path, PathBuf};
use std::process::Command;

use cde_agents::{Agent, AgentConfig, DeviceKind, GateSource, MANIFEST_FILE, Method, OPTIMIZER_FILE, Policy, burn_device};

use crate::common::{python_with, random_batch, random_observation, small_config};

/// Largest |action difference| allowed between another runtime and the Rust policy: float32
/// round-off through a few layers (different conv and GEMM summation orders), far below any
/// difference a wrong layer would make.
const RUNTIME_TOLERANCE: f64 = 1e-5;

/// Observations per cross-runtime check.
const FRAMES: usize = 8;

fn trained(config: AgentConfig, updates: u64) -> Agent {
    let mut agent = Agent::new(config.clone(), &burn_device(DeviceKind::Flex).unwrap(), 11).unwrap();
    for i in 0..updates {
        agent.update(&random_batch(&config, 4, i), 100 + i).unwrap();
    }
    agent
}

/// `count` observations and their masks, each laid out as `act_batch` reads them.
fn observations(config: &AgentConfig, count: usize) -> (Vec<u8>, Vec<u8>) {
    let (mut obs, mut masks) = (Vec::new(), Vec::new());
    for seed in 0..count as u64 {
        let (o, m) = random_observation(config, 1_000 + seed);
        obs.extend(o);
        masks.extend(m);
    }
    (obs, masks)
}

#[test]
fn policy_acts_as_the_agent_in_eval_mode_bit_for_bit() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let mut given_gate = small_config(Method::Cde);
    given_gate.cde.gate_source_eval = GateSource::Given;
    let configs = [small_config(Method::Rgb), small_config(Method::Cde), small_config(Method::Rgbm), small_config(Method::CdeRow3), given_gate];
    for config in configs {
        let label = format!("{} (gate_source_eval {:?})", config.method, config.cde.gate_source_eval);
        let mut agent = trained(config.clone(), 2);
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        let mut loaded = Agent::load(dir.path(), &device).unwrap();
        // The policy reads neither the optimizer moments nor anything else outside the weights.
        std::fs::remove_file(dir.path().join(OPTIMIZER_FILE)).unwrap();
        let policy = Policy::load(dir.path(), &device).unwrap();
        assert_eq!(policy.config(), agent.config(), "{label}");
        assert_eq!(policy.gate_source(), agent.gate_source(true), "{label}");
        let needs_masks = config.method.components().mask_input || policy.gate_source() == Some(GateSource::Given);
        for seed in 0..4 {
            let (obs, masks) = random_observation(&config, seed);
            let masks = needs_masks.then_some(&masks[..]);
            let expected = agent.act(&obs, masks, None, 1_000, true).unwrap();
            assert_eq!(policy.act(&obs, masks, None).unwrap(), expected, "{label}, seed {seed}");
            assert_eq!(loaded.act(&obs, masks, None, 1_000, true).unwrap(), expected, "{label}, seed {seed}");
        }
        let (obs, masks) = observations(&config, 3);
        let masks = needs_masks.then_some(&masks[..]);
        assert_eq!(policy.act_batch(&obs, masks, None, 3).unwrap(), agent.act_batch(&obs, masks, None, 3, 1_000, true).unwrap(), "{label}");
    }
}

#[test]
fn policy_errors_name_what_is_missing() {
    let device = burn_device(DeviceKind::Flex).unwrap();
    let text = Policy::load("/nonexistent/agent", &device).unwrap_err().to_string();
    assert!(text.contains(MANIFEST_FILE) && text.contains("checkpoint directory"), "{text}");
    let agent = trained(small_config(Method::Rgbm), 0);
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    let policy = Policy::load(dir.path(), &device).unwrap();
    let (obs, _) = random_observation(agent.config(), 0);
    let text = policy.act(&obs, None, None).unwrap_err().to_string();
    assert!(text.contains("RGBM"), "{text}");
    let text = policy.act(&obs[1..], None, None).unwrap_err().to_string();
    assert!(text.contains("observation"), "{text}");
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("scripts").join(name)
}

/// Writes u8 `data` of `shape` as a NumPy `.npy` file (format 1.0).
fn write_npy(path: &Path, shape: &[usize], data: &[u8]) {
    assert_eq!(shape.iter().product::<usize>(), data.len());
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let mut header = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': ({},), }}", dims.join(", "));
    // Magic, version and length take 10 bytes; the header ends in a newline at a multiple of 64.
    header.push_str(&" ".repeat((64 - (10 + header.len() + 1) % 64) % 64));
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend((header.len() as u16).to_le_bytes());
    bytes.extend(header.as_bytes());
    bytes.extend(data);
    std::fs::write(path, bytes).unwrap();
}

/// Runs `python args...`, returning its stdout as JSON; panics with its stderr on failure.
fn run_json(python: &Path, args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let output = Command::new(python).args(args).output().unwrap();
    assert!(output.status.success(), "{python:?} {args:?} failed:\n{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"))
}

fn floats(value: &serde_json::Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
}

fn max_abs_diff(got: &[f64], expected: &[f32]) -> f64 {
    assert_eq!(got.len(), expected.len());
    got.iter().zip(expected).map(|(g, e)| (g - f64::from(*e)).abs()).fold(0.0, f64::max)
}

/// Sets `cde.eps` in a saved checkpoint's manifest so that the decoder's predicted masks of the
/// test observations fall on both sides of it: the export's gate then takes both values, and
/// both c+ and c- reach the actor. Returns the gate the Rust agent's predicted masks give.
fn split_the_gate(agent: &Agent, dir: &Path, obs: &[u8], count: usize) -> Vec<f32> {
    let threshold = agent.config().cde.mask_threshold as f32;
    let plane = agent.config().image_size.pow(2);
    let probabilities = agent.predicted_mask_probabilities(obs, count).unwrap();
    let counts: Vec<u32> = probabilities.chunks(plane).map(|p| p.iter().filter(|&&v| v > threshold).count() as u32).collect();
    let mut sorted = counts.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert!(sorted.len() > 1, "every observation predicts {} mask pixels; pick other test frames", sorted[0]);
    let eps = sorted[sorted.len() / 2];
    let path = dir.join(MANIFEST_FILE);
    let mut manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    manifest["config"]["cde"]["eps"] = eps.into();
    std::fs::write(&path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    counts.iter().map(|&c| if c >= eps { 1.0 } else { 0.0 }).collect()
}

/// onnxruntime on an exported policy: prints every output, flattened, as JSON.
const RUN_ONNX: &str = r#"
import json, sys
import numpy as np
import onnxruntime as ort
session = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
feeds = {"frames": np.load(sys.argv[2])}
if len(sys.argv) > 3:
    feeds["masks"] = np.load(sys.argv[3])
outputs = session.run(None, feeds)
print(json.dumps({o.name: v.astype(np.float64).ravel().tolist() for o, v in zip(session.get_outputs(), outputs)}))
"#;

#[test]
fn onnx_export_matches_the_policy() {
    let packages = ["onnx", "onnxruntime", "safetensors", "numpy"];
    let Some(python) = python_with("import onnx, onnxruntime, safetensors.numpy, numpy", &packages, "venv-onnx", "the ONNX export check")
    else {
        return;
    };
    let device = burn_device(DeviceKind::Flex).unwrap();
    for method in [Method::Rgb, Method::Cde, Method::Rgbm] {
        let config = small_config(method);
        let agent = trained(config.clone(), 3);
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        let (obs, masks) = observations(&config, FRAMES);
        let rust_gate = (method == Method::Cde).then(|| split_the_gate(&agent, dir.path(), &obs, FRAMES));
        let policy = Policy::load(dir.path(), &device).unwrap();
        let mask_input = method.components().mask_input;
        let expected = policy.act_batch(&obs, mask_input.then_some(&masks[..]), None, FRAMES).unwrap();

        let model = dir.path().join("policy.onnx");
        let output = Command::new(&python).arg(script("export_onnx.py")).arg(dir.path()).arg(&model).output().unwrap();
        assert!(output.status.success(), "{method}: export_onnx.py failed:\n{}", String::from_utf8_lossy(&output.stderr));
        let (s, k, c) = (config.image_size, config.frame_stack, config.num_concepts);
        let frames = dir.path().join("frames.npy");
        write_npy(&frames, &[FRAMES, 3 * k, s, s], &obs);
        let mut args = vec![std::ffi::OsStr::new("-c"), RUN_ONNX.as_ref(), model.as_os_str(), frames.as_os_str()];
        let masks_file = dir.path().join("masks.npy");
        if mask_input {
            write_npy(&masks_file, &[FRAMES, k, c, s, s], &masks);
            args.push(masks_file.as_os_str());
        }
        let outputs = run_json(&python, &args);
        if let Some(rust_gate) = &rust_gate {
            let gate: Vec<f32> = floats(&outputs["gate"]).into_iter().map(|v| v as f32).collect();
            assert_eq!(&gate, rust_gate, "{method}: the exported gate p");
            assert!(gate.contains(&0.0) && gate.contains(&1.0), "{method}: {gate:?}");
        }
        let diff = max_abs_diff(&floats(&outputs["action"]), &expected);
        println!("{method}: ONNX vs Rust policy, max |action difference| over {FRAMES} observations = {diff:e}");
        assert!(diff <= RUNTIME_TOLERANCE, "{method}: ONNX actions differ from the Rust policy by {diff:e}");
    }
}

#[test]
fn onnx_export_refuses_a_gate_it_cannot_express() {
    let packages = ["onnx", "onnxruntime", "safetensors", "numpy"];
    let Some(python) = python_with("import onnx, onnxruntime, safetensors.numpy, numpy", &packages, "venv-onnx", "the ONNX export check")
    else {
        return;
    };
    let mut config = small_config(Method::Cde);
    config.cde.gate_source_eval = GateSource::Given;
    let dir = tempfile::tempdir().unwrap();
    trained(config, 0).save(dir.path()).unwrap();
    let output = Command::new(&python).arg(script("export_onnx.py")).arg(dir.path()).arg(dir.path().join("p.onnx")).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("gate_source_eval"), "{stderr}");
}

#[test]
#[ignore = "needs PyTorch (pip install torch): CI has no torch; run with --ignored where python3 imports torch"]
fn torch_rebuild_matches_the_policy() {
    let python = PathBuf::from(std::env::var("CDE_TORCH_PYTHON").unwrap_or_else(|_| "python3".to_owned()));
    let output = Command::new(&python).args(["-c", "import torch, safetensors.torch, numpy"]).output();
    let ok = output.as_ref().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{python:?} cannot import torch, safetensors and numpy (pip install torch safetensors numpy, or set \
         CDE_TORCH_PYTHON to a Python that can): {output:?}"
    );
    let device = burn_device(DeviceKind::Flex).unwrap();
    for method in [Method::Rgb, Method::Cde] {
        let config = small_config(method);
        let agent = trained(config.clone(), 3);
        let dir = tempfile::tempdir().unwrap();
        agent.save(dir.path()).unwrap();
        let (obs, _) = observations(&config, FRAMES);
        let expected = Policy::load(dir.path(), &device).unwrap().act_batch(&obs, None, None, FRAMES).unwrap();
        let frames = dir.path().join("frames.npy");
        let (s, k) = (config.image_size, config.frame_stack);
        write_npy(&frames, &[FRAMES, 3 * k, s, s], &obs);
        let outputs = run_json(&python, &[script("torch_policy.py").as_os_str(), dir.path().as_os_str(), frames.as_os_str()]);
        let diff = max_abs_diff(&floats(&outputs["action"]), &expected);
        println!("{method}: PyTorch vs Rust policy, max |action difference| over {FRAMES} observations = {diff:e}");
        assert!(diff <= RUNTIME_TOLERANCE, "{method}: PyTorch actions differ from the Rust policy by {diff:e}");
    }
}
