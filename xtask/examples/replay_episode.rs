//! Replays one stored training episode's actions in a fresh env with the run's config and seed,
//! and prints what the privileged state did: the tool point, the fingers, the task object, the
//! reward. The physics is deterministic, so this is the episode as it ran (checked against the
//! end-effector positions the replay stored); use it to chase an odd episode in a run's logs.
//!
//! ```text
//! cargo run --release --example replay_episode -- RUN_DIR EPISODE [--csv OUT.csv] [--every N]
//! cargo run --release --example replay_episode -- RUN_DIR --actions   # every episode's actions
//! ```
//!
//! `--actions` only reads the replay: per stored episode, the mean of each action component and
//! the fraction of components at the bound (|a| >= 0.99), to tell a policy whose mean sits at a
//! corner of the action box from exploration noise (which is clamped to the box, too).
//!
//! Rendering is off (the physics does not depend on it), so it runs in a fraction of a second.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use cde_core::{Action, Env, ReplayBuffer, TaskSpec, step_repeated};
use clap::Parser;
use xtask::TrainConfig;

/// Replays a stored episode's actions and prints its privileged state.
#[derive(Parser, Debug)]
struct Args {
    /// A run directory (config.toml and replay/).
    run_dir: PathBuf,
    /// The episode's index (`replay/episode_{INDEX:06}_{STEPS}.bin`; train.csv's `episode` - 1).
    #[arg(required_unless_present = "actions")]
    episode: Option<u64>,
    /// Print the stored actions' statistics of every episode instead of replaying one.
    #[arg(long)]
    actions: bool,
    /// Also write every step as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Print every Nth step (and every step where the object jumps).
    #[arg(long, default_value_t = 10)]
    every: usize,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let config = TrainConfig::load(&args.run_dir.join("config.toml"))?;
    let task = TaskSpec::get(&config.run.task)?;
    let spec = config.run.replay_spec(task.concepts.len(), task.action_dim);
    let (replay, _) = ReplayBuffer::open(spec, &args.run_dir)?;
    if args.actions {
        println!("episode,steps,saturated_fraction,mean_abs_action,{}", (0..task.action_dim).map(|i| format!("mean_a{i}")).collect::<Vec<_>>().join(","));
        for episode in replay.episodes() {
            let steps = episode.num_steps();
            let actions: Vec<&[f32]> = (1..=steps).map(|t| episode.action(t)).collect();
            let values = actions.iter().flat_map(|a| a.iter().copied());
            let count = (steps * task.action_dim).max(1) as f32;
            let saturated = values.clone().filter(|a| a.abs() >= 0.99).count() as f32 / count;
            let mean_abs = values.map(f32::abs).sum::<f32>() / count;
            let means: Vec<String> = (0..task.action_dim)
                .map(|i| format!("{:.3}", actions.iter().map(|a| a[i]).sum::<f32>() / steps.max(1) as f32))
                .collect();
            println!("{},{steps},{saturated:.3},{mean_abs:.3},{}", episode.index(), means.join(","));
        }
        return Ok(());
    }
    let episode = args.episode.expect("clap requires it without --actions");
    let stored = replay.episodes().find(|e| e.index() == episode).with_context(|| {
        let indices: Vec<u64> = replay.episodes().map(|e| e.index()).collect();
        format!("{} holds no episode {episode} (it holds {:?})", args.run_dir.display(), indices)
    })?;
    let mut env_config = config.env.clone();
    env_config.render = false;
    let mut env = cde_envs::make_env(task.id, &env_config, None)?;
    // The seed the training loop gave this episode.
    let seed = xtask::train::episode_seed(config.run.seed, episode);
    let obs = env.reset(seed)?;
    let drift = |t: usize, ee: [f32; 3]| {
        let want = stored.ee_pos(t);
        (0..3).map(|i| (ee[i] - want[i]).abs()).fold(0.0f32, f32::max)
    };
    let mut worst_drift = drift(0, obs.ee_pos);
    let mut csv = args.csv.as_ref().map(std::fs::File::create).transpose().context("creating the CSV")?;
    if let Some(out) = csv.as_mut() {
        writeln!(out, "t,reward,success,tcp_x,tcp_y,tcp_z,finger_0,finger_1,object_q,object_x,object_y,object_z,object_step_m")?;
    }
    println!("{:>4} {:>7} {:>4} {:>24} {:>13} {:>8} {:>26} {:>9}", "t", "reward", "succ", "tool point (m)", "fingers (mm)", "object q", "object (m)", "moved (m)");
    let mut previous = env.privileged().object_position_m;
    let (mut total, mut first_success, mut biggest) = (0.0f32, None, (0.0f32, 0usize));
    for t in 1..=stored.num_steps() {
        let step = step_repeated(&mut env, &Action::new(stored.action(t).to_vec()), config.run.action_repeat)?;
        let state = env.privileged();
        worst_drift = worst_drift.max(drift(t, step.obs.ee_pos));
        let moved = state.object_position_m.distance(previous);
        previous = state.object_position_m;
        total += step.reward;
        if state.success && first_success.is_none() {
            first_success = Some(t);
        }
        if moved > biggest.0 {
            biggest = (moved, t);
        }
        let (p, o, f) = (state.tcp_m, state.object_position_m, state.finger_opening_m);
        if t % args.every.max(1) == 0 || moved > 0.05 || step.done() {
            println!(
                "{t:>4} {:>7.3} {:>4} ({:>6.3}, {:>6.3}, {:>6.3}) ({:>5.1}, {:>5.1}) {:>8.3} ({:>7.2}, {:>7.2}, {:>7.2}) {moved:>9.4}",
                step.reward,
                u8::from(state.success),
                p.x,
                p.y,
                p.z,
                f[0] * 1e3,
                f[1] * 1e3,
                state.object_q,
                o.x,
                o.y,
                o.z
            );
        }
        if let Some(out) = csv.as_mut() {
            writeln!(
                out,
                "{t},{},{},{},{},{},{},{},{},{},{},{},{moved}",
                step.reward,
                u8::from(state.success),
                p.x,
                p.y,
                p.z,
                f[0],
                f[1],
                state.object_q,
                o.x,
                o.y,
                o.z
            )?;
        }
        if step.done() {
            break;
        }
    }
    println!(
        "episode {} ({} steps, seed {seed}): return {total:.2}, first success at step {}, largest object step {:.4} m at step {}; \
         largest end-effector difference from the stored one {worst_drift:.2e} m{}{}",
        episode,
        stored.num_steps(),
        first_success.map_or("-".to_owned(), |t| t.to_string()),
        biggest.0,
        biggest.1,
        if worst_drift > 1e-4 { " (NOT the stored episode: another build or config?)" } else { " (the stored episode)" },
        match env.privileged().object_half_size_m {
            half if half > 0.0 => format!("; cube {:.1} mm wide (fingers touch it at {:.1} mm each)", 2e3 * half, 1e3 * half),
            _ => String::new(),
        }
    );
    Ok(())
}

