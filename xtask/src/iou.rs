//! `xtask iou`: how good is a mask source? Rolls out each task's scripted solver (noise-free
//! actions, so the object is approached as a trained policy would) and random-action episodes (so
//! out-of-view frames are represented), renders the wrist camera, and measures the source's masks
//! against the renderer's ground truth, printed beside the paper's VLM IoU table.

use anyhow::{Context, Result};
use cde_core::{Action, Env, LabelledFrame, RecordedEpisode, TaskSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Records `episodes` scripted and `episodes` random rollouts of `task`, `steps` steps each.
pub fn record_rollouts(task: &TaskSpec, episodes: u32, steps: u32, seed: u64) -> Result<Vec<RecordedEpisode>> {
    let renderer = crate::train::renderer(84)?;
    let mut env = cde_envs::make_env(task.id, &cde_envs::EnvConfig::default(), Some(renderer))?;
    let mut policy = cde_envs::scripted_policy(task.id)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut recorded = Vec::new();
    for index in 0..2 * episodes {
        let scripted = index < episodes;
        let episode_seed = seed.wrapping_mul(7919).wrapping_add(u64::from(index));
        let obs = env.reset(episode_seed)?;
        policy.reset();
        let mut frames = vec![LabelledFrame::from(&obs)];
        for _ in 0..steps {
            let action = if scripted {
                policy.act(&env.privileged())?
            } else {
                Action::new((0..task.action_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect())
            };
            let step = env.step(&action)?;
            frames.push(LabelledFrame::from(&step.obs));
            if step.done() {
                break;
            }
        }
        recorded.push(RecordedEpisode { seed: episode_seed, frames });
    }
    Ok(recorded)
}

/// Measures the mask source `spec` on every task in `tasks` and prints the table.
pub fn run(tasks: &[String], spec: &str, episodes: u32, steps: u32, seed: u64) -> Result<String> {
    let mut reports = Vec::new();
    for id in tasks {
        let task = TaskSpec::get(id)?;
        let rollouts = record_rollouts(task, episodes, steps, seed).with_context(|| format!("recording {id} rollouts"))?;
        let mut source = cde_core::mask_source_from_spec(spec, task, seed)?;
        let report = cde_core::iou_report(source.as_mut(), &rollouts)?;
        println!("{id}: {} episodes, mean IoU over visible frames {:.3} ({})", report.episodes, report.mean_iou_visible(), report.source);
        reports.push((task.id, report));
    }
    let table: Vec<(&str, &cde_core::IouReport)> = reports.iter().map(|(id, report)| (*id, report)).collect();
    Ok(cde_core::format_iou_table(&table))
}
