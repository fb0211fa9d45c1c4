//! `xtask train`: DrQ-v2's training loop (facebookresearch/drqv2 `train.py`) around CDE-rs.
//!
//! The loop, [`Workspace::train`], reads as its stages, one function each:
//! - **start an episode** (`start_episode`): reset the env (seeded by the episode's number) and the
//!   mask source, open the episode in the replay;
//! - **evaluate** on schedule (`eval.rs`);
//! - **step** (`step`): act (uniform for the first `num_expl_steps`), update once the seed frames
//!   are in, step the env (`action_repeat` times), turn its ground-truth masks into the given masks,
//!   compute the intrinsic reward of the transition from the new observation (the paper's
//!   Algorithm 1, lines 4-8; `agent.intrinsic_timing = update` moves it into the update), store
//!   the transition;
//! - **end the episode** (`end_episode`): log its row, store it, stop on `run.max_wall_s`,
//!   checkpoint every `run.checkpoint_every_frames`;
//! - **finish**: the final evaluation and the last checkpoint.
//!
//! Around it: `trainer.rs` ([`Trainer`], user methods, a process's set-up), `resume.rs` (opening
//! a run directory, new or resumed, and the arithmetic of resuming), `checkpoint.rs` (writing,
//! swapping in and finding checkpoints), `eval.rs` (the loop's evaluations and `xtask eval`),
//! `logging.rs` (train.csv rows, TensorBoard scalars, timing, the progress bar) and
//! `observation.rs` (the frame stack the agent acts on).
//!
//! The run directory holds everything: `config.toml` (written first), `train.csv`, `eval.csv`,
//! `tb/` (TensorBoard), `replay/` (one file per finished episode), `checkpoints/`,
//! `eval/*.gif` (wrist camera with the given and predicted masks), `ee_positions.csv`.
//!
//! Resuming: the replay is the record of what was collected, the checkpoint of what was learnt.
//! Checkpoints are written at episode ends (and at every stop), so a checkpoint's counters and
//! the replay agree when it is written; a killed run may then finish more episodes before it
//! dies. A resumed run keeps those episodes and continues the counters after them
//! ([`resume_state`]): no collected step is lost or collected twice, and the agent's weights are
//! the checkpoint's, at most `run.checkpoint_every_frames` older than the data.
//!
//! Lines a researcher is meant to change are marked `// algorithm:`.

mod checkpoint;
mod eval;
mod logging;
mod observation;
mod resume;
mod trainer;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Result;
use cde_agents::Agent;
use cde_core::{Action, Batch, EpisodeBuilder, Env, FrameRecord, MaskSource, ReplayBuffer, step_repeated};
use cde_envs::TaskEnv;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use checkpoint::{CHECKPOINT_DIR, LATEST_FILE, latest_checkpoint};
pub use eval::{Acting, EpisodeOutcome, EvalNoise, EvalSummary, eval, run_episode};
pub use resume::{Resumed, holds_run, renderer, resume_state};
pub use trainer::{MethodContext, Trainer, UserMethod, gate_warning};

use crate::config::TrainConfig;
use crate::csvlog::CsvLog;
use crate::tensorboard::EventWriter;
use eval::Evaluation;
use logging::{EpisodeMeasures, MetricSums, Progress, Timing, lap};
use observation::{StackedObservation, clean_counts};

/// The loop counters saved with every checkpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopState {
    /// Agent steps taken so far.
    pub global_step: u64,
    /// Episodes finished so far.
    pub global_episode: u64,
    /// Training wall time before this process started (s), so `total_time` keeps counting.
    pub total_time_s: f64,
    /// Success rate of the last evaluation, for the progress bar.
    pub last_eval_success: Option<f64>,
}

/// What a finished (or interrupted) `train` reports.
#[derive(Debug)]
pub struct Summary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Agent steps taken.
    pub global_step: u64,
    /// Whether Ctrl-C or the wall-clock budget (`run.max_wall_s`) stopped it early.
    pub interrupted: bool,
    /// Whether it was the wall-clock budget.
    pub out_of_time: bool,
    /// Success rate of the last evaluation.
    pub last_eval_success: Option<f64>,
}

/// One training run: the DrQ-v2 `Workspace`.
struct Workspace {
    config: TrainConfig,
    run_dir: PathBuf,
    env: TaskEnv,
    eval_env: TaskEnv,
    masks: Box<dyn MaskSource>,
    /// A second source for evaluation, so that evaluating mid-episode leaves the training
    /// source's per-episode state (VLM-like tracking, an external segmenter's session) alone.
    eval_masks: Box<dyn MaskSource>,
    agent: Agent,
    replay: ReplayBuffer,
    /// One batch buffer for the whole run: a batch of 256 is ~45 MB, not worth reallocating.
    batch: Batch,
    rng: ChaCha8Rng,
    state: LoopState,
    /// The agent step of the last checkpoint written or loaded.
    checkpoint_step: Option<u64>,
    started: Instant,
    /// The update metrics since the last train.csv row.
    metrics: MetricSums,
    /// Where the loop's time went since the last train.csv row.
    timing: Timing,
    /// When the part of the loop being timed began.
    clock: Instant,
    train_log: CsvLog,
    eval_log: CsvLog,
    ee_log: CsvLog,
    tb: EventWriter,
}

/// The training episode under way: the replay's record of it, what the agent sees, and what its
/// train.csv row reports.
struct Episode {
    record: EpisodeBuilder,
    stack: StackedObservation,
    reward: f64,
    intrinsic: f64,
    success: bool,
    started: Instant,
    measures: EpisodeMeasures,
}

/// Why the loop stopped before `run.num_train_frames`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stop {
    /// Ctrl-C.
    Interrupted,
    /// The wall-clock budget, `run.max_wall_s`.
    OutOfTime,
}

impl Workspace {
    fn global_frame(&self) -> u64 {
        self.state.global_step * u64::from(self.config.run.action_repeat)
    }

    fn total_time_s(&self) -> f64 {
        self.state.total_time_s + self.started.elapsed().as_secs_f64()
    }

    /// Seconds since the part of the loop being timed began; the next part begins.
    fn lap(&mut self) -> f64 {
        lap(&mut self.clock)
    }

    /// The loop, until `run.num_train_frames`, Ctrl-C (`stop`) or the wall-clock budget.
    fn train(&mut self, stop: &AtomicBool) -> Result<Summary> {
        let num_train_steps = self.config.run.num_train_steps();
        let mut progress = Progress::new(num_train_steps, self.state.global_step);
        let mut episode = None;
        let mut stopped = None;
        while self.state.global_step < num_train_steps {
            if stop.load(Ordering::SeqCst) {
                stopped = Some(Stop::Interrupted);
                break;
            }
            // Start an episode (after storing the one that ended).
            if episode.is_none() {
                episode = Some(self.start_episode()?);
            }
            if self.state.global_step % self.config.run.eval_every_steps() == 0 && self.config.run.num_eval_episodes > 0 {
                let clock = Instant::now();
                self.evaluate(Evaluation::Periodic)?;
                self.timing.eval += clock.elapsed().as_secs_f64();
            }
            let ended = self.step(episode.as_mut().expect("an episode is open"), &mut progress)?;
            if ended {
                stopped = self.end_episode(episode.take().expect("an episode is open"), num_train_steps)?;
                if stopped.is_some() {
                    break;
                }
            }
        }
        self.finish(stopped, progress)
    }

    /// Resets the env and the mask source for the next episode and opens it in the replay with its
    /// first observation.
    fn start_episode(&mut self) -> Result<Episode> {
        let seed = episode_seed(self.config.run.seed, self.state.global_episode);
        let obs = self.env.reset(seed)?;
        self.write_concept_object()?;
        self.masks.reset(seed)?;
        let given = self.masks.masks(&obs.rgb, &obs.masks)?;
        let clean = clean_counts(&obs.masks);
        let record = self.replay.start_episode(FrameRecord::new(&obs.rgb, &given, obs.ee_pos).with_clean_counts(&clean))?;
        let mut stack = StackedObservation::new(self.config.run.frame_stack);
        stack.reset(obs.rgb, given, clean);
        let measures = EpisodeMeasures::new();
        Ok(Episode { record, stack, reward: 0.0, intrinsic: 0.0, success: false, started: Instant::now(), measures })
    }

    /// One agent step of `episode`; returns whether the episode ended.
    fn step(&mut self, episode: &mut Episode, progress: &mut Progress) -> Result<bool> {
        let run = &self.config.run;
        let (action_repeat, batch_size, num_seed_steps) = (run.action_repeat, run.batch_size, run.num_seed_steps());
        self.clock = Instant::now();
        // algorithm: act, then learn from the replay once the seed frames are in.
        let action = episode.stack.act(&mut self.agent, self.state.global_step, false)?;
        self.timing.act += self.lap();
        if self.state.global_step >= num_seed_steps && self.agent.should_update(self.state.global_step) && !self.replay.is_empty() {
            self.replay.sample_into(&mut self.batch, batch_size, true, &mut self.rng)?;
            self.timing.sample += self.lap();
            let metrics = self.agent.update(&self.batch, self.state.global_step)?;
            self.timing.update += self.lap();
            self.metrics.add(metrics.iter());
            progress.updated();
        }

        let step = step_repeated(&mut self.env, &Action::new(action.clone()), action_repeat)?;
        self.timing.env += self.lap();
        // The given masks are stored as masks; of the ground truth, only each concept's pixel count.
        let given = self.masks.masks(&step.obs.rgb, &step.obs.masks)?;
        let clean = clean_counts(&step.obs.masks);
        self.timing.masks += self.lap();
        episode.stack.push(step.obs.rgb.clone(), given.clone(), clean.clone());
        // algorithm: Algorithm 1, lines 4-8: r_int_t from o_{t+1}, stored with the transition.
        let intrinsic = episode.stack.collection_reward(&mut self.agent, self.state.global_step)?;
        self.timing.intrinsic += self.lap();
        let record = FrameRecord::new(&step.obs.rgb, &given, step.obs.ee_pos).with_clean_counts(&clean);
        episode.record.push_with_intrinsic(&action, step.reward, intrinsic, step.terminated, record)?;
        episode.reward += f64::from(step.reward);
        episode.intrinsic += f64::from(intrinsic);
        episode.success |= step.info.success;
        episode.measures.observe(self.env.measures(), &clean);
        episode.measures.observe_action(&action);
        self.state.global_step += 1;
        let [x, y, z] = step.obs.ee_pos.map(f64::from);
        self.ee_log.write(&[("frame".into(), self.global_frame() as f64), ("x".into(), x), ("y".into(), y), ("z".into(), z)])?;
        progress.stepped(self.state.global_step, self.state.last_eval_success);
        let done = step.done();
        if done && step.info.physics_blowup {
            eprintln!("warning: physics went non-finite in episode {}; the episode was cut", self.state.global_episode);
        }
        if !done {
            // An episode's end times its own storing and logging.
            self.timing.store_and_log += self.lap();
        }
        Ok(done)
    }

    /// Logs the ended `episode`'s train.csv row, then stores it (a kill between the two leaves a
    /// row past the replay's last episode, which `--resume` truncates and redoes, instead of a
    /// stored episode without its row); then stops on the wall-clock budget, or checkpoints when
    /// one is due.
    fn end_episode(&mut self, episode: Episode, num_train_steps: u64) -> Result<Option<Stop>> {
        let length = episode.record.num_steps() as f64;
        self.state.global_episode += 1;
        let mut row = vec![
            ("frame".to_owned(), self.global_frame() as f64),
            ("step".to_owned(), self.state.global_step as f64),
            ("episode".to_owned(), self.state.global_episode as f64),
            ("episode_reward".to_owned(), episode.reward),
            ("episode_intrinsic_reward".to_owned(), episode.intrinsic),
            ("episode_length".to_owned(), length),
            ("episode_success".to_owned(), f64::from(u8::from(episode.success))),
            ("fps".to_owned(), length * f64::from(self.config.run.action_repeat) / episode.started.elapsed().as_secs_f64().max(1e-9)),
            ("total_time".to_owned(), self.total_time_s()),
            // The size once this episode is stored; exact until `replay_buffer_size` starts
            // evicting whole episodes.
            ("buffer_size".to_owned(), (self.replay.num_transitions() + episode.record.num_steps()) as f64),
        ];
        row.extend(episode.measures.columns());
        row.extend(self.metrics.take_means());
        self.timing.store_and_log += self.lap();
        row.extend(std::mem::take(&mut self.timing).columns());
        self.log_train(&row)?;
        self.replay.finish_episode(episode.record)?;
        // The wall-clock budget is checked between episodes, so stopping loses no collected step
        // and every invocation makes progress; the stop checkpoints in `finish`.
        let max_wall_s = self.config.run.max_wall_s;
        if max_wall_s > 0.0 && self.started.elapsed().as_secs_f64() >= max_wall_s {
            return Ok(Some(Stop::OutOfTime));
        }
        // Checkpoints at episode ends, where the counters and the replay agree; the last one is
        // written after the final evaluation.
        if self.checkpoint_due() && self.state.global_step < num_train_steps {
            self.checkpoint()?;
        }
        self.timing.store_and_log += self.lap();
        Ok(None)
    }

    /// After the loop: the final evaluation (unless stopped early), and a checkpoint at every stop
    /// (the end of the run, Ctrl-C, the wall-clock budget) unless this step's is already written.
    fn finish(&mut self, stopped: Option<Stop>, progress: Progress) -> Result<Summary> {
        let run = &self.config.run;
        let interrupted = stopped.is_some();
        if !interrupted && run.num_eval_episodes > 0 {
            self.evaluate(if run.final_eval_episodes > 0 { Evaluation::Final } else { Evaluation::Periodic })?;
        }
        if self.checkpoint_step != Some(self.state.global_step) || !interrupted {
            self.checkpoint()?;
        }
        self.tb.flush()?;
        progress.finish();
        Ok(Summary {
            run_dir: self.run_dir.clone(),
            global_step: self.state.global_step,
            interrupted,
            out_of_time: stopped == Some(Stop::OutOfTime),
            last_eval_success: self.state.last_eval_success,
        })
    }
}

/// Env seed of training episode `episode` of a run seeded `run_seed`: distinct per run seed and
/// per episode. Replaying a stored episode resets the env with it.
pub fn episode_seed(run_seed: u64, episode: u64) -> u64 {
    run_seed.wrapping_mul(1_000_003).wrapping_add(episode)
}
