//! Opening a run directory, new or resumed: the envs, mask sources, replay and agent of a
//! [`Workspace`], and the arithmetic of resuming. The replay is the record of what was collected,
//! the checkpoint of what was learnt: a resumed run continues the counters after the newest
//! stored episode ([`resume_state`]) with the checkpoint's agent, and drops the log rows written
//! after that step.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use cde_agents::{Agent, burn_device};
use cde_core::{Batch, ReplayBuffer, TaskSpec};
use cde_render::{Renderer, RendererBuilder};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::eval::EVAL_SEED_OFFSET;
use super::logging::{MetricSums, Timing};
use super::trainer::{UserMethod, build_methods};
use super::{CHECKPOINT_DIR, LATEST_FILE, LoopState, Workspace, latest_checkpoint};
use crate::config::TrainConfig;
use crate::csvlog::{self, CsvLog};
use crate::tensorboard::EventWriter;

/// Builds the wgpu renderer for the wrist camera (one per process; lavapipe on a CPU machine).
pub fn renderer(size: u32) -> Result<Arc<Renderer>> {
    let renderer = RendererBuilder::new().size(size, size).build().context("starting the renderer")?;
    tracing::info!(adapter = %renderer.adapter_info(), "renderer ready");
    Ok(Arc::new(renderer))
}

impl Workspace {
    pub(super) fn new(config: TrainConfig, run_dir: &Path, resume: bool, methods: &[UserMethod]) -> Result<Workspace> {
        let task = TaskSpec::get(&config.run.task)?;
        let renderer = renderer(config.run.image_size)?;
        let env = cde_envs::make_env(task.id, &config.env, Some(renderer.clone()))?;
        let eval_env = cde_envs::make_env(task.id, &config.env, Some(renderer))?;
        let masks = cde_core::mask_source_from_spec(&config.run.mask_source.to_string(), task, config.run.seed)?;
        let eval_masks = cde_core::mask_source_from_spec(&config.run.mask_source.to_string(), task, config.run.seed ^ EVAL_SEED_OFFSET)?;
        tracing::info!(masks = %masks.describe(), "mask source");
        let device = burn_device(config.run.device)?;
        let spec = config.run.replay_spec(task.concepts.len(), task.action_dim);
        let (replay, report) = ReplayBuffer::open(spec, run_dir)?;
        for skipped in &report.skipped {
            eprintln!("warning: skipped replay file {}: {}", skipped.path.display(), skipped.reason);
        }
        let checkpoint = if resume { existing_checkpoint(run_dir)? } else { None };
        let (agent, saved) = match &checkpoint {
            Some(checkpoint) => {
                let state: LoopState = serde_json::from_slice(
                    &std::fs::read(checkpoint.join("state.json")).with_context(|| format!("reading {}/state.json", checkpoint.display()))?,
                )
                .with_context(|| format!("{}/state.json is corrupt", checkpoint.display()))?;
                // Fresh instances of the user's methods; their state comes from the checkpoint.
                let extra = build_methods(methods, &config, &device)?;
                let agent = Agent::load_with_explorations(checkpoint.join("agent"), &device, extra)
                    .with_context(|| format!("loading {}", checkpoint.display()))?;
                (agent, state)
            }
            // No checkpoint yet: the agent of step 0 is the one its seed builds.
            None => {
                let extra = build_methods(methods, &config, &device)?;
                (Agent::with_explorations(config.agent.clone(), &device, config.run.seed, extra)?, LoopState::default())
            }
        };
        let state = if resume {
            let resumed = resume_state(saved, replay.episodes().map(|e| (e.index(), e.num_steps())));
            let agent_from = checkpoint.as_ref().map_or("its seed (no checkpoint yet)".to_owned(), |c| c.display().to_string());
            println!(
                "resuming {} at step {} (episode {}) with the agent of {agent_from}; replay holds {} episodes / {} transitions",
                run_dir.display(),
                resumed.state.global_step,
                resumed.state.global_episode,
                replay.num_episodes(),
                replay.num_transitions()
            );
            if resumed.later_episodes > 0 {
                println!(
                    "the checkpoint (step {}, episode {}) is older than the replay: the {} episodes ({} steps) finished \
                     after it are kept and counted, and the agent goes on from its weights of step {} (the updates after \
                     that were lost with the process)",
                    saved.global_step, saved.global_episode, resumed.later_episodes, resumed.later_steps, saved.global_step
                );
            }
            if resumed.missing_episodes > 0 {
                eprintln!(
                    "warning: {} episodes finished after the checkpoint are not in the replay (skipped as damaged, or \
                     evicted): the step count leaves out their steps",
                    resumed.missing_episodes
                );
            }
            resumed.state
        } else {
            saved
        };
        // Rows logged after the checkpoint are written again by this run, so step counts stay
        // continuous. Train rows and positions up to the checkpoint's frame were written before it;
        // an evaluation at that frame ran after it (it opens the next step) and is redone.
        let last_frame = state.global_step * u64::from(config.run.action_repeat);
        csvlog::truncate_after(&run_dir.join("train.csv"), last_frame)?;
        csvlog::truncate_after(&run_dir.join("ee_positions.csv"), last_frame)?;
        if last_frame > 0 {
            csvlog::truncate_after(&run_dir.join("eval.csv"), last_frame - 1)?;
        }
        let rng = ChaCha8Rng::seed_from_u64(config.run.seed ^ state.global_step.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        Ok(Workspace {
            run_dir: run_dir.to_path_buf(),
            env,
            eval_env,
            masks,
            eval_masks,
            agent,
            replay,
            batch: Batch::default(),
            rng,
            state,
            checkpoint_step: checkpoint.is_some().then_some(saved.global_step),
            started: Instant::now(),
            metrics: MetricSums::default(),
            timing: Timing::default(),
            clock: Instant::now(),
            train_log: CsvLog::open(&run_dir.join("train.csv"))?,
            eval_log: CsvLog::open(&run_dir.join("eval.csv"))?,
            ee_log: CsvLog::open(&run_dir.join("ee_positions.csv"))?,
            tb: EventWriter::create(&run_dir.join("tb"))?,
            config,
        })
    }
}

/// What [`resume_state`] found.
#[derive(Debug, PartialEq)]
pub struct Resumed {
    /// The counters to continue from.
    pub state: LoopState,
    /// Episodes in the replay finished after the checkpoint.
    pub later_episodes: u64,
    /// Their steps.
    pub later_steps: u64,
    /// Episodes after the checkpoint's that the replay lacks (below its newest one).
    pub missing_episodes: u64,
}

/// The counters a resumed run continues from: the checkpoint's `saved` counters plus the episodes
/// of the replay (`(index, steps)` of each) that finished after the checkpoint was written, i.e.
/// those with an index at or past its `global_episode` (a killed run may store several before
/// the next checkpoint). Those episodes are kept and counted, so frames, episode numbers and env
/// seeds continue after them and no step is collected twice; only the agent's updates since the
/// checkpoint are lost. A checkpoint written mid-episode (Ctrl-C) counts the steps of the episode
/// it cut, which the replay never stored; nothing after it is in the replay.
pub fn resume_state(saved: LoopState, episodes: impl Iterator<Item = (u64, usize)>) -> Resumed {
    let mut later: Vec<(u64, usize)> = episodes.filter(|&(index, _)| index >= saved.global_episode).collect();
    later.sort_unstable();
    let later_steps: u64 = later.iter().map(|&(_, steps)| steps as u64).sum();
    let next_episode = later.last().map_or(saved.global_episode, |&(index, _)| index + 1);
    let later_episodes = later.len() as u64;
    let missing_episodes = next_episode - saved.global_episode - later_episodes;
    let state = LoopState { global_step: saved.global_step + later_steps, global_episode: next_episode, ..saved };
    Resumed { state, later_episodes, later_steps, missing_episodes }
}

/// Whether `run_dir` holds a run to resume: a checkpoint, or finished episodes in its replay.
pub fn holds_run(run_dir: &Path) -> bool {
    let has_episodes = std::fs::read_dir(run_dir.join("replay")).is_ok_and(|entries| {
        entries.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().ends_with(".bin"))
    });
    has_episodes || run_dir.join(CHECKPOINT_DIR).join(LATEST_FILE).exists()
}

/// The newest checkpoint of `run_dir`, or `None` when it has none yet (a run killed before its
/// first checkpoint, whose replay still holds every finished episode).
fn existing_checkpoint(run_dir: &Path) -> Result<Option<PathBuf>> {
    if !run_dir.join(CHECKPOINT_DIR).join(LATEST_FILE).exists() {
        anyhow::ensure!(
            holds_run(run_dir),
            "{} holds no run to resume (no checkpoint, no finished episode); start it with --run-dir instead",
            run_dir.display()
        );
        return Ok(None);
    }
    latest_checkpoint(run_dir).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;


    fn saved(global_step: u64, global_episode: u64) -> LoopState {
        LoopState { global_step, global_episode, total_time_s: 12.5, last_eval_success: Some(0.5) }
    }

    #[test]
    fn a_resume_counts_the_episodes_finished_after_the_checkpoint() {
        // Checkpoint after episodes 0..3 (90 steps); the run stored 3 and 4 before it was killed.
        let replay = [(0, 30), (1, 30), (2, 30), (3, 25), (4, 30)];
        let resumed = resume_state(saved(90, 3), replay.into_iter());
        assert_eq!(resumed.state, LoopState { global_step: 145, global_episode: 5, ..saved(90, 3) });
        assert_eq!((resumed.later_episodes, resumed.later_steps, resumed.missing_episodes), (2, 55, 0));

        // The replay and the checkpoint agree (the usual case, and Ctrl-C mid-episode, whose
        // cut episode the checkpoint counts and the replay never stored).
        let resumed = resume_state(saved(100, 3), replay[..3].iter().copied());
        assert_eq!(resumed.state, saved(100, 3));
        assert_eq!((resumed.later_episodes, resumed.missing_episodes), (0, 0));

        // No checkpoint yet: the counters of step 0 plus the whole replay.
        let resumed = resume_state(LoopState::default(), replay.into_iter());
        assert_eq!((resumed.state.global_step, resumed.state.global_episode), (145, 5));

        // An episode after the checkpoint that the replay skipped (damaged) is reported.
        let resumed = resume_state(saved(90, 3), [(0, 30), (4, 30), (1, 30)].into_iter());
        assert_eq!((resumed.state.global_step, resumed.state.global_episode, resumed.missing_episodes), (120, 5, 1));
    }

    #[test]
    fn a_run_directory_holds_a_run_once_it_has_an_episode_or_a_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        assert!(!holds_run(dir.path()));
        std::fs::create_dir_all(dir.path().join("replay")).unwrap();
        std::fs::write(dir.path().join("replay/episode_000000_30.bin.tmp"), b"").unwrap();
        assert!(!holds_run(dir.path()), "an unfinished episode is not a run");
        assert!(existing_checkpoint(dir.path()).unwrap_err().to_string().contains("no run to resume"));
        std::fs::write(dir.path().join("replay/episode_000000_30.bin"), b"").unwrap();
        assert!(holds_run(dir.path()));
        assert_eq!(existing_checkpoint(dir.path()).unwrap(), None);

        // A new run refuses it before writing its config.toml over the run's own.
        std::fs::write(dir.path().join("config.toml"), "the run's own").unwrap();
        let config = TrainConfig::resolve(crate::config::Preset::Quick, None, &[]).unwrap();
        let err = super::super::trainer::train(config, dir.path(), false, &[]).unwrap_err().to_string();
        assert!(err.contains("already holds a run") && err.contains("--resume"), "{err}");
        assert_eq!(std::fs::read_to_string(dir.path().join("config.toml")).unwrap(), "the run's own");
    }
}
