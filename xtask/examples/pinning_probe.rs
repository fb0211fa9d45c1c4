//! Offline probe of corner pinning: a fresh agent of a run's config takes DrQ-v2 updates on the
//! run's first stored episodes only (no new data), and every few updates prints the update's
//! metrics, `actor_mean_saturated` (the fraction of the actor's mean components tanh(mu) at
//! |.| >= 0.99) first. With the same episodes exported (`--export`),
//! `scripts/drqv2_torch_probe.py` runs the same updates with a PyTorch DrQ-v2, so a pinning that
//! both show belongs to the algorithm on these data, one that only this shows to CDE-rs.
//!
//! ```text
//! cargo run --release --example pinning_probe -- RUN_DIR --episodes 7 --updates 700 --every 20 \
//!     [--seed 0] [--step 2000] [--set agent.lr=3e-5 ...] [--csv OUT.csv] [--export DIR]
//! ```
//!
//! `--step` is the agent step the updates are taken at (it sets the exploration std's schedule,
//! held fixed over the probe); the default is the run's first update step.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use cde_agents::{Agent, burn_device};
use cde_core::{ReplayBuffer, TaskSpec};
use clap::Parser;
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use xtask::{Preset, TrainConfig};

/// Takes DrQ-v2 updates on a run's first episodes and prints the actor's saturation.
#[derive(Parser, Debug)]
struct Args {
    /// A run directory (config.toml and replay/).
    run_dir: PathBuf,
    /// How many of the run's first stored episodes to learn from.
    #[arg(long, default_value_t = 7)]
    episodes: usize,
    /// Updates to take.
    #[arg(long, default_value_t = 700)]
    updates: u64,
    /// Print (and write) every Nth update's metrics.
    #[arg(long, default_value_t = 20)]
    every: u64,
    /// Seed of the agent's initial weights and of the replay sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Agent step the updates are taken at (default: the run's `num_seed_frames` in steps).
    #[arg(long)]
    step: Option<u64>,
    /// `key=value` overrides of the run's config (e.g. `agent.lr=3e-5`).
    #[arg(long = "set")]
    overrides: Vec<String>,
    /// Write the printed rows as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Export the episodes for `scripts/drqv2_torch_probe.py`: `frames.u8` (`[E, T+1, 3, H, W]`)
    /// and `episodes.json` (shapes, actions, rewards, discounts, nstep, discount factor).
    #[arg(long)]
    export: Option<PathBuf>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let config = TrainConfig::resolve(Preset::Paper, Some(&args.run_dir.join("config.toml")), &args.overrides)?;
    let task = TaskSpec::get(&config.run.task)?;
    let spec = config.run.replay_spec(task.concepts.len(), task.action_dim);

    // A replay of the first `--episodes` episodes only: their files, linked into a scratch dir.
    let scratch = std::env::temp_dir().join(format!("pinning_probe_{}", std::process::id()));
    let replay_dir = scratch.join("replay");
    std::fs::create_dir_all(&replay_dir)?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(args.run_dir.join("replay"))
        .with_context(|| format!("{} has no replay/", args.run_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .collect();
    files.sort();
    anyhow::ensure!(
        files.len() >= args.episodes,
        "{} holds {} episodes, fewer than --episodes {}",
        args.run_dir.display(),
        files.len(),
        args.episodes
    );
    for file in &files[..args.episodes] {
        std::os::unix::fs::symlink(file, replay_dir.join(file.file_name().expect("a file name")))?;
    }
    let (replay, _) = ReplayBuffer::load(spec, &scratch)?;
    std::fs::remove_dir_all(&scratch)?;
    println!("{} episodes, {} transitions from {}", replay.num_episodes(), replay.num_transitions(), args.run_dir.display());
    if let Some(dir) = &args.export {
        export(&replay, config.run.nstep, config.run.discount, dir)?;
    }

    let device = burn_device(config.run.device)?;
    let mut agent = Agent::new(config.agent.clone(), &device, args.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let step = args.step.unwrap_or_else(|| config.run.num_seed_steps());
    let mut batch = cde_core::Batch::default();
    let mut csv = args.csv.as_ref().map(std::fs::File::create).transpose().context("creating the CSV")?;
    for update in 1..=args.updates {
        replay.sample_into(&mut batch, config.run.batch_size, true, &mut rng)?;
        let metrics = agent.update(&batch, step)?;
        if update % args.every == 0 || update == 1 {
            if update == 1 {
                let names: Vec<&str> = metrics.iter().map(|(n, _)| n).collect();
                println!("update,{}", names.join(","));
                if let Some(out) = csv.as_mut() {
                    writeln!(out, "update,{}", names.join(","))?;
                }
            }
            let values: Vec<String> = metrics.iter().map(|(_, v)| format!("{v:.5}")).collect();
            println!("{update},{}", values.join(","));
            if let Some(out) = csv.as_mut() {
                writeln!(out, "{update},{}", values.join(","))?;
            }
        }
    }
    Ok(())
}

/// Writes the replay's episodes as raw frames and a JSON of the per-step columns.
fn export(replay: &ReplayBuffer, nstep: usize, discount: f32, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut frames = std::io::BufWriter::new(std::fs::File::create(dir.join("frames.u8"))?);
    let (mut actions, mut rewards, mut discounts) = (Vec::new(), Vec::new(), Vec::new());
    let mut steps = None;
    for episode in replay.episodes() {
        let n = episode.num_steps();
        anyhow::ensure!(steps.is_none_or(|s| s == n), "the exported episodes must have one length");
        steps = Some(n);
        for t in 0..=n {
            frames.write_all(episode.frame_chw(t))?;
        }
        actions.push((0..=n).map(|t| episode.action(t).to_vec()).collect::<Vec<_>>());
        rewards.push((0..=n).map(|t| episode.reward(t)).collect::<Vec<_>>());
        discounts.push((0..=n).map(|t| episode.discount(t)).collect::<Vec<_>>());
    }
    let first = replay.episodes().next().context("no episodes to export")?.frame(0);
    let json = serde_json::json!({
        "episodes": actions.len(), "steps": steps, "height": first.height(), "width": first.width(),
        "nstep": nstep, "discount": discount,
        "actions": actions, "rewards": rewards, "discounts": discounts,
    });
    std::fs::write(dir.join("episodes.json"), serde_json::to_vec(&json)?)?;
    println!("exported {} episodes to {}", replay.num_episodes(), dir.display());
    Ok(())
}
