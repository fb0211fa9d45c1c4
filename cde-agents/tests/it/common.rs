//! Small configs and synthetic batches shared by the tests.

use std::path::{Path, PathBuf};
use std::process::Command;

use cde_agents::{AgentConfig, Method};
use cde_core::Batch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A config small enough for many updates per second on a CPU, through the same fields users
/// have. DRND's Atari convs need 36 px; everything else runs at 20.
pub fn small_config(method: Method) -> AgentConfig {
    let mut config = AgentConfig {
        method,
        image_size: if method.components().drnd { 36 } else { 20 },
        frame_stack: 2,
        num_concepts: 1,
        action_dim: 3,
        num_filters: 4,
        feature_dim: 8,
        hidden_dim: 16,
        num_expl_steps: 0,
        ..AgentConfig::default()
    };
    config.cde.embedding_dim = 6;
    config.cde.eps = 5;
    config.drnd.output_dim = 8;
    config
}

/// A batch of random frames and actions; masks are random rectangles (some empty, so the gate
/// sees both p = 0 and p = 1) when the method uses masks.
pub fn random_batch(config: &AgentConfig, batch_size: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = config.image_size;
    let k = config.frame_stack;
    let c = if config.method.uses_masks() { config.num_concepts } else { 0 };
    let frames = batch_size * 3 * k * s * s;
    let masks = |rng: &mut ChaCha8Rng| {
        let mut out = vec![0u8; batch_size * k * c * s * s];
        for plane in out.chunks_mut(s * s) {
            if rng.random_bool(0.3) {
                continue;
            }
            let (x0, y0) = (rng.random_range(0..s / 2), rng.random_range(0..s / 2));
            let (w, h) = (rng.random_range(2..s / 2), rng.random_range(2..s / 2));
            for y in y0..y0 + h {
                for x in x0..x0 + w {
                    plane[y * s + x] = 1;
                }
            }
        }
        out
    };
    let obs_masks = masks(&mut rng);
    let next_obs_masks = masks(&mut rng);
    Batch {
        batch_size,
        frame_stack: k,
        height: s,
        width: s,
        num_concepts: c,
        action_dim: config.action_dim,
        obs: (0..frames).map(|_| rng.random()).collect(),
        next_obs: (0..frames).map(|_| rng.random()).collect(),
        // Clean counts equal to the given masks' counts (the ground-truth source).
        obs_clean_counts: newest_counts(&obs_masks, batch_size, k, c, s * s),
        next_obs_clean_counts: newest_counts(&next_obs_masks, batch_size, k, c, s * s),
        obs_masks,
        next_obs_masks,
        action: (0..batch_size * config.action_dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
        reward: (0..batch_size).map(|_| rng.random_range(0.0..1.0)).collect(),
        discount: (0..batch_size).map(|_| if rng.random_bool(0.1) { 0.0 } else { 0.99f32.powi(3) }).collect(),
        ee_pos: vec![0.0; batch_size * 3],
        ..Batch::default()
    }
    .with_unshifted_counts()
}

/// The pixel count of each concept in the newest frame of `[B, K, C, H, W]` masks: `[B, C]`.
pub fn newest_counts(masks: &[u8], batch_size: usize, k: usize, c: usize, plane: usize) -> Vec<u32> {
    let mut out = Vec::with_capacity(batch_size * c);
    for sample in masks.chunks_exact((k * c * plane).max(1)).take(batch_size) {
        for mask in sample[(k - 1) * c * plane..].chunks_exact(plane) {
            out.push(mask.iter().filter(|&&m| m != 0).count() as u32);
        }
    }
    out
}

/// One observation of random pixels `[3K, H, W]` and its masks `[K, C, H, W]`.
pub fn random_observation(config: &AgentConfig, seed: u64) -> (Vec<u8>, Vec<u8>) {
    let batch = random_batch(&AgentConfig { method: Method::Cde, ..config.clone() }, 1, seed);
    (batch.obs, batch.obs_masks)
}

/// A Python that imports `modules` (`import_line`): the system's `python3` if it does, else a
/// venv made for these tests under the target directory with `pip install packages`. Without
/// `python3` on PATH it panics naming the packages, unless `CDE_TESTS_WITHOUT_PYTHON=1` says Python
/// is knowingly absent (then `None`, and the test says it skipped); a venv or pip failure panics
/// with pip's message.
pub fn python_with(import_line: &str, packages: &[&str], venv_name: &str, what: &str) -> Option<PathBuf> {
    let imports = |python: &Path| Command::new(python).args(["-c", import_line]).output().is_ok_and(|o| o.status.success());
    if let Err(err) = Command::new("python3").arg("--version").output() {
        if std::env::var("CDE_TESTS_WITHOUT_PYTHON").as_deref() == Ok("1") {
            println!("SKIPPED (CDE_TESTS_WITHOUT_PYTHON=1): {what} needs python3 with {}", packages.join(", "));
            return None;
        }
        panic!(
            "{what} needs python3 on PATH ({err}) and the pip packages {}: install python3 and python3-venv \
             (Debian: apt-get install python3 python3-venv; the test pip-installs the packages into a venv), or set \
             CDE_TESTS_WITHOUT_PYTHON=1 to skip it knowingly",
            packages.join(", ")
        );
    }
    let system = PathBuf::from("python3");
    if imports(&system) {
        return Some(system);
    }
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(venv_name);
    let python = venv.join("bin").join("python");
    if !imports(&python) {
        let run = |command: &mut Command| {
            let output = command.output().unwrap();
            assert!(output.status.success(), "{what}: {command:?} failed:\n{}", String::from_utf8_lossy(&output.stderr));
        };
        run(Command::new("python3").arg("-m").arg("venv").arg(&venv));
        run(Command::new(&python).args(["-m", "pip", "install", "--quiet"]).args(packages));
    }
    Some(python)
}
