//! `xtask train`: DrQ-v2's training loop (facebookresearch/drqv2 `train.py`) around CDE-rs.
//!
//! Per agent step: finish and store the episode when it ended (then log, and checkpoint every
//! `run.checkpoint_every_frames`), evaluate
//! on schedule, act (uniform for the first `num_expl_steps`), update once the seed frames are in,
//! step the env (`action_repeat` times), turn its ground-truth masks into the given masks, compute
//! the intrinsic reward of the transition from the new observation (the paper's Algorithm 1,
//! lines 4-8; `agent.intrinsic_timing = update` moves it into the update), store the transition.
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

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use cde_agents::burn::tensor::Device;
use cde_agents::{Agent, AgentConfig, Exploration, GateSource, burn_device};
use cde_core::{
    Action, Env, FrameRecord, FrameStack, Image, Mask, MaskSource, MaskSpec, Observation, ReplayBuffer, TaskSpec,
    step_repeated,
};
use cde_envs::TaskEnv;
use cde_render::{Renderer, RendererBuilder};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::csvlog::{self, CsvLog};
use cde_core::write_atomic;
use crate::tensorboard::EventWriter;
use crate::video;

/// Where checkpoints live inside a run directory.
pub const CHECKPOINT_DIR: &str = "checkpoints";
/// The file in [`CHECKPOINT_DIR`] that names the newest complete checkpoint.
pub const LATEST_FILE: &str = "latest";
/// How many complete checkpoints are kept (the newest ones).
const CHECKPOINTS_KEPT: usize = 2;
/// Env seeds of `xtask eval`'s episodes are offset so they never coincide with training seeds
/// (the loop's evaluations draw theirs from [`cde_core::EvalEpisodes::episode_seed`]).
const EVAL_SEED_OFFSET: u64 = 1 << 40;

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

/// Builds the wgpu renderer for the wrist camera (one per process; lavapipe on a CPU machine).
pub fn renderer(size: u32) -> Result<Arc<Renderer>> {
    let renderer = RendererBuilder::new().size(size, size).build().context("starting the renderer")?;
    tracing::info!(adapter = %renderer.adapter_info(), "renderer ready");
    Ok(Arc::new(renderer))
}

/// The pixel count of each ground-truth mask: what the replay keeps of the ground truth, for a
/// visibility gate on the clean masks.
fn clean_counts(truth: &[Mask]) -> Vec<u32> {
    truth.iter().map(Mask::count).collect()
}

/// What the agent sees of the last `frame_stack` steps: the frames and the given masks of each,
/// and the clean (ground-truth) pixel counts of the newest. Training and evaluation act through it.
struct StackedObservation {
    frames: FrameStack<Image>,
    masks: FrameStack<Vec<Mask>>,
    clean_counts: Vec<u32>,
}

impl StackedObservation {
    fn new(frame_stack: usize) -> StackedObservation {
        StackedObservation { frames: FrameStack::new(frame_stack), masks: FrameStack::new(frame_stack), clean_counts: Vec::new() }
    }

    /// Starts an episode: the reset observation fills the whole stack.
    fn reset(&mut self, rgb: Image, given: Vec<Mask>, clean_counts: Vec<u32>) {
        self.frames.reset(rgb);
        self.masks.reset(given);
        self.clean_counts = clean_counts;
    }

    /// Adds the observation after a step, dropping the oldest.
    fn push(&mut self, rgb: Image, given: Vec<Mask>, clean_counts: Vec<u32>) {
        self.frames.push(rgb);
        self.masks.push(given);
        self.clean_counts = clean_counts;
    }

    /// The stacked frames, `[3K, H, W]`, oldest first.
    fn chw(&self) -> Vec<u8> {
        self.frames.to_chw()
    }

    /// The given masks of every stacked frame, `[K, C, H, W]` bytes (0/1): RGBM's extra input
    /// channels, and what a `given` gate counts.
    fn mask_input(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for masks in self.masks.iter() {
            for mask in masks {
                mask.write_bytes(&mut out);
            }
        }
        out
    }

    /// The newest frame's given masks.
    fn newest_masks(&self) -> &[Mask] {
        self.masks.latest().map_or(&[], Vec::as_slice)
    }

    /// `agent.act` on this stack, handing the agent what it reads in this mode: the masks (RGBM
    /// input, or a `given` gate) and the clean counts (a `clean` gate).
    fn act(&self, agent: &mut Agent, step: u64, eval_mode: bool) -> Result<Vec<f32>> {
        let source = agent.gate_source(eval_mode);
        let needs_masks = agent.config().method.components().mask_input || source == Some(GateSource::Given);
        let masks = needs_masks.then(|| self.mask_input());
        let clean = (source == Some(GateSource::Clean)).then_some(&self.clean_counts[..]);
        Ok(agent.act(&self.chw(), masks.as_deref(), clean, step, eval_mode)?)
    }

    /// The intrinsic reward of the transition that led to this stack's newest frame, computed
    /// at collection time by the methods that do so ([`Agent::collection_rewards`]).
    fn collection_reward(&self, agent: &mut Agent, step: u64) -> Result<f32> {
        let masks = agent.config().method.uses_masks().then(|| self.mask_input());
        Ok(agent.collection_rewards(&self.chw(), masks.as_deref(), 1, step)?[0])
    }
}

/// Why a run's training gate cannot see visibility, if it cannot: with i.i.d. pixel noise and the
/// gate counting the given masks (the paper's literal setting, kept as the default), a given mask
/// of an object out of view still has `eps` pixels or more on nearly every frame, so p is always 1
/// and c- never trains.
pub fn gate_warning(config: &TrainConfig) -> Option<String> {
    let agent = &config.agent;
    let MaskSpec::Noise { flip_probability: q } = config.run.mask_source else { return None };
    if !agent.method.components().negative_embedding || agent.cde.gate_source_train != GateSource::Given {
        return None;
    }
    let pixels = (config.run.image_size as u64).pow(2);
    let open = 1.0 - binomial_below(pixels, q, u64::from(agent.cde.eps));
    (open > 0.99).then(|| {
        format!(
            "warning: with masks noise:{q} the training gate p = 1[#given pixels >= {eps}] is open on {:.1}% of the \
             frames where the object is out of view (a {pixels}-pixel mask gets ~{:.0} flipped pixels), so p is \
             ~always 1 and c- never trains. This is the paper's literal setting; set \
             agent.cde.gate_source_train=clean to gate on the ground truth's pixel count.",
            100.0 * open,
            q * pixels as f64,
            eps = agent.cde.eps,
        )
    })
}

/// P(X < k) for X ~ Binomial(n, q).
fn binomial_below(n: u64, q: f64, k: u64) -> f64 {
    if q <= 0.0 {
        return if k > 0 { 1.0 } else { 0.0 };
    }
    if q >= 1.0 {
        return if k > n { 1.0 } else { 0.0 };
    }
    let mut term = (1.0 - q).powf(n as f64);
    let mut total = 0.0;
    for i in 0..k.min(n + 1) {
        total += term;
        term *= (n - i) as f64 / (i + 1) as f64 * q / (1.0 - q);
    }
    total.min(1.0)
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
    rng: ChaCha8Rng,
    state: LoopState,
    /// The agent step of the last checkpoint written or loaded.
    checkpoint_step: Option<u64>,
    started: Instant,
    train_log: CsvLog,
    eval_log: CsvLog,
    ee_log: CsvLog,
    tb: EventWriter,
}

impl Workspace {
    fn new(config: TrainConfig, run_dir: &Path, resume: bool, methods: &[UserMethod]) -> Result<Workspace> {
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
            rng,
            state,
            checkpoint_step: checkpoint.is_some().then_some(saved.global_step),
            started: Instant::now(),
            train_log: CsvLog::open(&run_dir.join("train.csv"))?,
            eval_log: CsvLog::open(&run_dir.join("eval.csv"))?,
            ee_log: CsvLog::open(&run_dir.join("ee_positions.csv"))?,
            tb: EventWriter::create(&run_dir.join("tb"))?,
            config,
        })
    }

    fn global_frame(&self) -> u64 {
        self.state.global_step * u64::from(self.config.run.action_repeat)
    }

    fn total_time_s(&self) -> f64 {
        self.state.total_time_s + self.started.elapsed().as_secs_f64()
    }

    fn train(&mut self, stop: &AtomicBool) -> Result<Summary> {
        let run = self.config.run.clone();
        let num_train_steps = run.num_train_steps();
        let progress = ProgressBar::new(num_train_steps).with_position(self.state.global_step);
        progress.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}<{eta_precise}] {bar:30} {pos}/{len} steps  {msg}")
                .expect("progress template is valid"),
        );
        let mut episode = None;
        let mut stack = StackedObservation::new(run.frame_stack);
        let (mut episode_reward, mut episode_intrinsic, mut episode_success, mut episode_start) = (0.0f64, 0.0f64, false, Instant::now());
        let mut metrics_sum: Vec<(String, f64)> = Vec::new();
        let mut metrics_count = 0usize;
        let (mut updates_since, mut rate_clock, mut steps_since) = (0u64, Instant::now(), 0u64);
        let (mut interrupted, mut out_of_time) = (false, false);
        let mut batch = cde_core::Batch::default();
        let mut timing = Timing::default();
        let mut measures = EpisodeMeasures::new();

        while self.state.global_step < num_train_steps {
            if stop.load(Ordering::SeqCst) {
                interrupted = true;
                break;
            }
            // Start an episode (after storing the one that ended).
            if episode.is_none() {
                let seed = episode_seed(self.config.run.seed, self.state.global_episode);
                let obs = self.env.reset(seed)?;
                self.write_concept_object()?;
                self.masks.reset(seed)?;
                let given = self.masks.masks(&obs.rgb, &obs.masks)?;
                let clean = clean_counts(&obs.masks);
                let record = FrameRecord::new(&obs.rgb, &given, obs.ee_pos).with_clean_counts(&clean);
                episode = Some(self.replay.start_episode(record)?);
                stack.reset(obs.rgb, given, clean);
                (episode_reward, episode_intrinsic, episode_success, episode_start) = (0.0, 0.0, false, Instant::now());
                measures = EpisodeMeasures::new();
            }
            if self.state.global_step % run.eval_every_steps() == 0 && run.num_eval_episodes > 0 {
                let clock = Instant::now();
                self.evaluate(Evaluation::Periodic)?;
                timing.eval += clock.elapsed().as_secs_f64();
            }

            // algorithm: act, then learn from the replay once the seed frames are in.
            let mut clock = Instant::now();
            let action = stack.act(&mut self.agent, self.state.global_step, false)?;
            timing.act += lap(&mut clock);
            if self.state.global_step >= run.num_seed_steps() && self.agent.should_update(self.state.global_step) && !self.replay.is_empty() {
                // One batch buffer for the whole run: a batch of 256 is ~45 MB, not worth reallocating.
                self.replay.sample_into(&mut batch, run.batch_size, true, &mut self.rng)?;
                timing.sample += lap(&mut clock);
                let metrics = self.agent.update(&batch, self.state.global_step)?;
                timing.update += lap(&mut clock);
                accumulate(&mut metrics_sum, metrics.iter());
                metrics_count += 1;
                updates_since += 1;
            }

            let step = step_repeated(&mut self.env, &Action::new(action.clone()), run.action_repeat)?;
            timing.env += lap(&mut clock);
            let (done, physics_blowup) = (step.done(), step.info.physics_blowup);
            // The given masks are stored as masks; of the ground truth, only each concept's pixel count.
            let given = self.masks.masks(&step.obs.rgb, &step.obs.masks)?;
            let clean = clean_counts(&step.obs.masks);
            timing.masks += lap(&mut clock);
            stack.push(step.obs.rgb.clone(), given.clone(), clean.clone());
            // algorithm: Algorithm 1, lines 4-8: r_int_t from o_{t+1}, stored with the transition.
            let intrinsic = stack.collection_reward(&mut self.agent, self.state.global_step)?;
            timing.intrinsic += lap(&mut clock);
            let record = FrameRecord::new(&step.obs.rgb, &given, step.obs.ee_pos).with_clean_counts(&clean);
            let episode_builder = episode.as_mut().expect("an episode is open");
            episode_builder.push_with_intrinsic(&action, step.reward, intrinsic, step.terminated, record)?;
            episode_reward += f64::from(step.reward);
            episode_intrinsic += f64::from(intrinsic);
            episode_success |= step.info.success;
            measures.observe(self.env.measures(), &clean);
            measures.observe_action(&action);
            self.state.global_step += 1;
            steps_since += 1;
            let frame = self.global_frame() as f64;
            let [x, y, z] = step.obs.ee_pos.map(f64::from);
            self.ee_log.write(&[("frame".into(), frame), ("x".into(), x), ("y".into(), y), ("z".into(), z)])?;
            progress.set_position(self.state.global_step);
            if rate_clock.elapsed().as_secs_f64() > 2.0 {
                let seconds = rate_clock.elapsed().as_secs_f64();
                let eval = self.state.last_eval_success.map_or("–".to_owned(), |s| format!("{s:.2}"));
                progress.set_message(format!(
                    "{:.1} env steps/s  {:.2} updates/s  last eval success {eval}",
                    steps_since as f64 / seconds,
                    updates_since as f64 / seconds
                ));
                (rate_clock, steps_since, updates_since) = (Instant::now(), 0, 0);
            }

            if done {
                if physics_blowup {
                    eprintln!("warning: physics went non-finite in episode {}; the episode was cut", self.state.global_episode);
                }
                // The row is logged before the episode is stored: a kill between the two leaves a
                // row past the replay's last episode, which `--resume` truncates and redoes,
                // instead of a stored episode without its row.
                let finished = episode.take().expect("an episode is open");
                let length = finished.num_steps() as f64;
                self.state.global_episode += 1;
                let mut row = vec![
                    ("frame".to_owned(), self.global_frame() as f64),
                    ("step".to_owned(), self.state.global_step as f64),
                    ("episode".to_owned(), self.state.global_episode as f64),
                    ("episode_reward".to_owned(), episode_reward),
                    ("episode_intrinsic_reward".to_owned(), episode_intrinsic),
                    ("episode_length".to_owned(), length),
                    ("episode_success".to_owned(), f64::from(u8::from(episode_success))),
                    ("fps".to_owned(), length * f64::from(run.action_repeat) / episode_start.elapsed().as_secs_f64().max(1e-9)),
                    ("total_time".to_owned(), self.total_time_s()),
                    // The size once this episode is stored; exact until `replay_buffer_size` starts
                    // evicting whole episodes.
                    ("buffer_size".to_owned(), (self.replay.num_transitions() + finished.num_steps()) as f64),
                ];
                row.extend(measures.columns());
                row.extend(metrics_sum.iter().map(|(name, total)| (name.clone(), total / metrics_count.max(1) as f64)));
                timing.store_and_log += lap(&mut clock);
                row.extend(std::mem::take(&mut timing).columns());
                self.log_train(&row)?;
                self.replay.finish_episode(finished)?;
                (metrics_sum, metrics_count) = (Vec::new(), 0);
                // The wall-clock budget is checked between episodes, so stopping loses no
                // collected step and every invocation makes progress; the stop checkpoints below.
                if run.max_wall_s > 0.0 && self.started.elapsed().as_secs_f64() >= run.max_wall_s {
                    (interrupted, out_of_time) = (true, true);
                    break;
                }
                // Checkpoints at episode ends, where the counters and the replay agree; the last
                // one is written after the final evaluation.
                if self.checkpoint_due() && self.state.global_step < num_train_steps {
                    self.checkpoint()?;
                }
                timing.store_and_log += lap(&mut clock);
            } else {
                timing.store_and_log += lap(&mut clock);
            }
        }
        if !interrupted && run.num_eval_episodes > 0 {
            self.evaluate(if run.final_eval_episodes > 0 { Evaluation::Final } else { Evaluation::Periodic })?;
        }
        // Every stop checkpoints: the end of the run, Ctrl-C, the wall-clock budget.
        if self.checkpoint_step != Some(self.state.global_step) || !interrupted {
            self.checkpoint()?;
        }
        self.tb.flush()?;
        progress.finish_and_clear();
        Ok(Summary {
            run_dir: self.run_dir.clone(),
            global_step: self.state.global_step,
            interrupted,
            out_of_time,
            last_eval_success: self.state.last_eval_success,
        })
    }

    /// Writes where the concept object is (for the heatmaps' marker), once per run directory.
    fn write_concept_object(&self) -> Result<()> {
        let path = self.run_dir.join(crate::plot::CONCEPT_OBJECT_FILE);
        if path.exists() {
            return Ok(());
        }
        let state = self.env.privileged();
        let object = crate::plot::ConceptObject {
            name: self.env.spec().concepts.join(", "),
            position_m: state.grasp_point_m.to_array().map(f64::from),
        };
        Ok(write_atomic(&path, &serde_json::to_vec_pretty(&object)?)?)
    }

    fn log_train(&mut self, row: &[(String, f64)]) -> Result<()> {
        self.train_log.write(row)?;
        let frame = self.global_frame();
        for (name, value) in row.iter().filter(|(n, _)| !["frame", "step", "episode"].contains(&n.as_str())) {
            let tag = if name.starts_with("timing/") {
                name.clone()
            } else if name.starts_with("episode") || ["fps", "total_time", "buffer_size"].contains(&name.as_str()) {
                format!("train/{name}")
            } else {
                format!("losses/{name}")
            };
            self.tb.scalar(&tag, *value as f32, frame)?;
        }
        Ok(())
    }

    /// Deterministic evaluation episodes (`num_eval_episodes`, or `final_eval_episodes` for the
    /// end-of-run one), their starts drawn as `run.eval_episodes_from` says; CDE acts from its own
    /// predicted gate (deployment mode), RGBM is given masks as in training. The first episode
    /// becomes a GIF. Logs success-once and success-at-end rates to eval.csv and TensorBoard.
    fn evaluate(&mut self, kind: Evaluation) -> Result<()> {
        let run = self.config.run.clone();
        let started = Instant::now();
        let (episodes, evaluation) = match kind {
            // Numbered by the step it happens at, so a resumed run draws what it would have.
            Evaluation::Periodic => (run.num_eval_episodes, self.state.global_step / run.eval_every_steps()),
            Evaluation::Final => (run.final_eval_episodes, cde_core::EvalEpisodes::FINAL),
        };
        let (mut rewards, mut lengths, mut successes, mut at_end) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut gif_frames = Vec::new();
        for index in 0..episodes {
            let seed = run.eval_episodes_from.episode_seed(run.seed, evaluation, u64::from(index));
            let obs = self.eval_env.reset(seed)?;
            self.eval_masks.reset(seed)?;
            let acting = Acting { step: self.state.global_step, record: index == 0, noise: None };
            let outcome = run_episode(&mut self.eval_env, &mut self.agent, self.eval_masks.as_mut(), obs, &run, acting)?;
            rewards.push(outcome.reward);
            lengths.push(outcome.length as f64);
            successes.push(f64::from(u8::from(outcome.success)));
            at_end.push(f64::from(u8::from(outcome.success_at_end)));
            if index == 0 {
                gif_frames = outcome.frames;
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let (success_rate, success_at_end_rate) = (mean(&successes), mean(&at_end));
        let frame = self.global_frame();
        let is_final = kind == Evaluation::Final;
        self.eval_log.write(&[
            ("frame".into(), frame as f64),
            ("step".into(), self.state.global_step as f64),
            ("episode".into(), self.state.global_episode as f64),
            ("episode_reward".into(), mean(&rewards)),
            ("episode_length".into(), mean(&lengths)),
            ("success_rate".into(), success_rate),
            ("success_at_end_rate".into(), success_at_end_rate),
            ("episodes".into(), f64::from(episodes)),
            ("final".into(), f64::from(u8::from(is_final))),
            ("total_time".into(), self.total_time_s()),
        ])?;
        let prefix = if is_final { "eval_final" } else { "eval" };
        self.tb.scalar(&format!("{prefix}/episode_reward"), mean(&rewards) as f32, frame)?;
        self.tb.scalar(&format!("{prefix}/success_rate"), success_rate as f32, frame)?;
        self.tb.scalar(&format!("{prefix}/success_at_end_rate"), success_at_end_rate as f32, frame)?;
        self.state.last_eval_success = Some(success_rate);
        if !gif_frames.is_empty() {
            let name = if is_final { format!("final_frame_{frame:09}.gif") } else { format!("frame_{frame:09}.gif") };
            let path = self.run_dir.join("eval").join(name);
            let gif = video::write_gif(&path, &gif_frames)?;
            // The same GIF in TensorBoard's Images tab, where it plays.
            self.tb.image(&format!("{prefix}/episode"), &gif.bytes, gif.width, gif.height, frame)?;
        }
        self.tb.flush()?;
        println!(
            "{} at frame {frame}: success rate {success_rate:.2} (at the end {success_at_end_rate:.2}) over {episodes} \
             {} episodes, mean reward {:.1} ({:.1}s)",
            if is_final { "final eval" } else { "eval" },
            run.eval_episodes_from.name(),
            mean(&rewards),
            started.elapsed().as_secs_f64()
        );
        Ok(())
    }

    /// Whether `run.checkpoint_every_frames` have passed since the last checkpoint (never with 0).
    fn checkpoint_due(&self) -> bool {
        let every = self.config.run.checkpoint_every_frames;
        let repeat = u64::from(self.config.run.action_repeat);
        let last_frame = self.checkpoint_step.unwrap_or(0) * repeat;
        every > 0 && self.global_frame() >= last_frame + every
    }

    /// Writes `checkpoints/step_N/{agent/, state.json, config.toml}` under a temporary name, renames
    /// it into place, then points `checkpoints/latest` at it; older checkpoints beyond the newest
    /// two are deleted. A crash at any point leaves the previous checkpoint intact.
    fn checkpoint(&mut self) -> Result<()> {
        let dir = self.run_dir.join(CHECKPOINT_DIR);
        let name = format!("step_{:012}", self.state.global_step);
        let tmp = dir.join(format!(".{name}.tmp"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
        }
        std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        self.agent.save(tmp.join("agent"))?;
        let mut state = self.state;
        state.total_time_s = self.total_time_s();
        write_atomic(&tmp.join("state.json"), &serde_json::to_vec_pretty(&state)?)?;
        write_atomic(&tmp.join("config.toml"), self.config.to_toml()?.as_bytes())?;
        install_checkpoint(&dir, &name, &tmp, usize::MAX)?;
        self.checkpoint_step = Some(self.state.global_step);
        Ok(())
    }
}

/// Which evaluation [`Workspace::evaluate`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Evaluation {
    /// Every `eval_every_frames`: `num_eval_episodes` episodes.
    Periodic,
    /// At the end of the run: `final_eval_episodes` episodes from a stream of their own.
    Final,
}

/// What one evaluation episode gave.
pub struct EpisodeOutcome {
    /// Sum of rewards.
    pub reward: f64,
    /// Steps.
    pub length: u64,
    /// Whether the success test held after some step (the reset state does not count):
    /// success-once, the paper's and DrQ-v2's measure.
    pub success: bool,
    /// Whether it held after the episode's last step (ManiSkill's `success_at_end`): a door
    /// opened and then let fall shut counts for `success` only.
    pub success_at_end: bool,
    /// Recorded GIF panels (when asked for).
    pub frames: Vec<video::Panel>,
}

impl EpisodeOutcome {
    fn new() -> EpisodeOutcome {
        EpisodeOutcome { reward: 0.0, length: 0, success: false, success_at_end: false, frames: Vec::new() }
    }

    /// Counts one step after the reset: its reward and whether the success test held after it.
    fn observe(&mut self, reward: f32, success: bool) {
        self.reward += f64::from(reward);
        self.length += 1;
        self.success |= success;
        self.success_at_end = success;
    }
}

/// How [`run_episode`] acts.
pub struct Acting {
    /// The agent step the policy is at (DrQ-v2's `act` takes it; the mean ignores it).
    pub step: u64,
    /// Record GIF panels.
    pub record: bool,
    /// Gaussian noise of this std added to the deterministic action (then clipped to the action
    /// bound), from this generator: a policy's competence apart from its exploration noise.
    pub noise: Option<(f32, ChaCha8Rng)>,
}

/// Runs one evaluation episode from `obs`: the deterministic policy, plus the noise `acting`
/// asks for. The agent gets masks only where it reads them in evaluation (RGBM's input, or a
/// `given` eval gate) and clean counts only for a `clean` eval gate; by default CDE decides
/// visibility from its own decoder.
pub fn run_episode(
    env: &mut TaskEnv,
    agent: &mut Agent,
    masks: &mut dyn MaskSource,
    mut obs: Observation,
    run: &cde_core::RunConfig,
    mut acting: Acting,
) -> Result<EpisodeOutcome> {
    let mut stack = StackedObservation::new(run.frame_stack);
    stack.reset(obs.rgb.clone(), masks.masks(&obs.rgb, &obs.masks)?, clean_counts(&obs.masks));
    // Success counts from the first step after the reset, never the reset state itself.
    let mut outcome = EpisodeOutcome::new();
    let has_decoder = agent.config().method.components().positive_embedding;
    loop {
        if acting.record {
            let predicted = if has_decoder { agent.predicted_masks(&stack.chw(), 1)?.remove(0) } else { Vec::new() };
            outcome.frames.push(video::Panel { rgb: obs.rgb.clone(), given: stack.newest_masks().to_vec(), predicted });
        }
        let mut action = stack.act(agent, acting.step, true)?;
        if let Some((std, rng)) = acting.noise.as_mut() {
            add_clipped_noise(&mut action, *std, rng);
        }
        let result = step_repeated(env, &Action::new(action), run.action_repeat)?;
        outcome.observe(result.reward, result.info.success);
        let given = masks.masks(&result.obs.rgb, &result.obs.masks)?;
        stack.push(result.obs.rgb.clone(), given, clean_counts(&result.obs.masks));
        let done = result.done();
        obs = result.obs;
        if done {
            return Ok(outcome);
        }
    }
}

/// `a + std * N(0, 1)` per component, clipped to the action bound, as DrQ-v2 explores.
fn add_clipped_noise(action: &mut [f32], std: f32, rng: &mut ChaCha8Rng) {
    use rand::Rng;
    let bound = cde_agents::ACTION_BOUND as f32;
    for a in action.iter_mut() {
        let n: f32 = rng.sample(rand_distr::StandardNormal);
        *a = (*a + std * n).clamp(-bound, bound);
    }
}

/// How one training episode explored, from the env's ground truth (never the agent's input), so
/// exploration shows in the curves before any success does: the fraction of steps with the
/// concept object in view (its ground-truth mask has at least
/// [`cde_core::PAPER_VISIBILITY_THRESHOLD_PX`] pixels), the minimum and mean distance from the
/// tool point to the object's grasp point, and the task joint's best progress toward its success
/// threshold in [0, 1] (`cde_envs::ExplorationMeasures`). The steps after the reset count.
///
/// Of the actions taken it keeps the mean absolute component and the fraction of components at
/// the bound (|a| >= [`SATURATED_ACTION`]): a policy pinned against a side of the workspace box
/// shows as a fraction near 1 (`episode_action_saturated_fraction`, `episode_mean_abs_action`).
#[derive(Debug, Default)]
struct EpisodeMeasures {
    steps: u64,
    visible: u64,
    min_distance_m: f64,
    sum_distance_m: f64,
    best_progress: f64,
    action_components: u64,
    saturated_components: u64,
    sum_abs_action: f64,
}

/// An action component at least this far from 0 counts as saturated (the actor's tanh and the
/// exploration noise's clip bound it at 1).
const SATURATED_ACTION: f32 = 0.99;

impl EpisodeMeasures {
    fn new() -> EpisodeMeasures {
        EpisodeMeasures { min_distance_m: f64::INFINITY, ..EpisodeMeasures::default() }
    }

    /// One step's measures and the clean pixel count of each concept in its frame.
    fn observe(&mut self, measures: cde_envs::ExplorationMeasures, clean_counts: &[u32]) {
        let distance = f64::from(measures.object_distance_m);
        self.steps += 1;
        self.visible += u64::from(clean_counts.iter().any(|&c| c >= cde_core::PAPER_VISIBILITY_THRESHOLD_PX));
        self.min_distance_m = self.min_distance_m.min(distance);
        self.sum_distance_m += distance;
        self.best_progress = self.best_progress.max(f64::from(measures.progress));
    }

    /// One action the agent took (before the env clips it).
    fn observe_action(&mut self, action: &[f32]) {
        self.action_components += action.len() as u64;
        self.saturated_components += action.iter().filter(|a| a.abs() >= SATURATED_ACTION).count() as u64;
        self.sum_abs_action += action.iter().map(|a| f64::from(a.abs())).sum::<f64>();
    }

    fn columns(&self) -> Vec<(String, f64)> {
        let steps = self.steps.max(1) as f64;
        let components = self.action_components.max(1) as f64;
        vec![
            ("episode_visible_fraction".to_owned(), self.visible as f64 / steps),
            ("episode_min_distance_m".to_owned(), self.min_distance_m),
            ("episode_mean_distance_m".to_owned(), self.sum_distance_m / steps),
            ("episode_best_progress".to_owned(), self.best_progress),
            ("episode_action_saturated_fraction".to_owned(), self.saturated_components as f64 / components),
            ("episode_mean_abs_action".to_owned(), self.sum_abs_action / components),
        ]
    }
}

/// Seconds the loop spent in each of its parts during one training episode, logged in
/// `train.csv` as `timing/*` (the episode's checkpoint and the logging of the episode before are
/// in `store_and_log`; an evaluation run at the episode's start is in `eval`).
#[derive(Debug, Default)]
struct Timing {
    /// The policy's forward pass on the current observation (`Agent::act`).
    act: f64,
    /// Drawing the replay batch.
    sample: f64,
    /// Agent updates.
    update: f64,
    /// The env's steps: physics and rendering the wrist camera.
    env: f64,
    /// The mask source turning ground truth into the given masks.
    masks: f64,
    /// Collection-time intrinsic rewards (`Agent::collection_rewards`).
    intrinsic: f64,
    /// Storing transitions, the episode file, logs and the checkpoint.
    store_and_log: f64,
    /// Evaluation episodes.
    eval: f64,
}

impl Timing {
    fn columns(&self) -> Vec<(String, f64)> {
        [
            ("act", self.act),
            ("sample", self.sample),
            ("update", self.update),
            ("env", self.env),
            ("masks", self.masks),
            ("intrinsic", self.intrinsic),
            ("store_and_log", self.store_and_log),
            ("eval", self.eval),
        ]
        .into_iter()
        .map(|(name, seconds)| (format!("timing/{name}_s"), seconds))
        .collect()
    }
}

/// Seconds since `clock`, which restarts.
fn lap(clock: &mut Instant) -> f64 {
    let seconds = clock.elapsed().as_secs_f64();
    *clock = Instant::now();
    seconds
}

fn accumulate<'a>(sum: &mut Vec<(String, f64)>, metrics: impl Iterator<Item = (&'a str, f64)>) {
    for (name, value) in metrics {
        match sum.iter_mut().find(|(n, _)| n == name) {
            Some((_, total)) => *total += value,
            None => sum.push((name.to_owned(), value)),
        }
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

/// Swaps the complete checkpoint `tmp` in as `dir/name`, points `latest` at it and prunes all but
/// the newest [`CHECKPOINTS_KEPT`]; nothing is deleted before its replacement is in place, so a
/// crash between any two of these operations leaves an intact checkpoint that
/// [`latest_checkpoint`] finds. A checkpoint of the same step (a stop right after a resume) is
/// first moved aside, not deleted. `ops` stops after that many filesystem operations (tests
/// simulate a crash with it; `usize::MAX` runs them all).
fn install_checkpoint(dir: &Path, name: &str, tmp: &Path, ops: usize) -> Result<()> {
    let target = dir.join(name);
    let aside = dir.join(format!(".{name}.old"));
    let mut done = 0usize;
    let mut step = |op: &mut dyn FnMut() -> Result<()>| -> Result<bool> {
        if done >= ops {
            return Ok(false);
        }
        op()?;
        done += 1;
        Ok(true)
    };
    if target.exists() {
        if aside.exists() && !step(&mut || Ok(std::fs::remove_dir_all(&aside).with_context(|| format!("removing {}", aside.display()))?))? {
            return Ok(());
        }
        if !step(&mut || Ok(std::fs::rename(&target, &aside).with_context(|| format!("moving {} aside", target.display()))?))? {
            return Ok(());
        }
    }
    if !step(&mut || Ok(std::fs::rename(tmp, &target).with_context(|| format!("renaming {} to {}", tmp.display(), target.display()))?))? {
        return Ok(());
    }
    if !step(&mut || Ok(write_atomic(&dir.join(LATEST_FILE), name.as_bytes())?))? {
        return Ok(());
    }
    if aside.exists() && !step(&mut || Ok(std::fs::remove_dir_all(&aside).with_context(|| format!("removing {}", aside.display()))?))? {
        return Ok(());
    }
    // What earlier crashed writes left: staged or moved-aside checkpoints (this write's own are
    // gone by now), and all but the newest complete checkpoints.
    let debris: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(".step_")))
        .collect();
    let mut kept = checkpoint_dirs(dir)?;
    kept.sort();
    for stale in debris.iter().chain(kept.iter().rev().skip(CHECKPOINTS_KEPT)) {
        if !step(&mut || Ok(std::fs::remove_dir_all(stale).with_context(|| format!("removing old checkpoint {}", stale.display()))?))? {
            return Ok(());
        }
    }
    Ok(())
}

/// The `step_*` directories of a checkpoint folder (complete or not).
fn checkpoint_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step_")))
        .collect())
}

/// Whether a checkpoint directory holds everything a resume reads (the agent's manifest is
/// written last, so its presence means the agent is complete).
fn is_complete_checkpoint(dir: &Path) -> bool {
    ["state.json", "config.toml"].iter().all(|f| dir.join(f).is_file()) && dir.join("agent").join(cde_agents::MANIFEST_FILE).is_file()
}

/// The checkpoint `checkpoints/latest` names in `run_dir`, or, where that one is missing or
/// incomplete (a crash while a checkpoint was swapped in), the newest complete one, with a warning.
pub fn latest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    let checkpoints = run_dir.join(CHECKPOINT_DIR);
    let latest = checkpoints.join(LATEST_FILE);
    let name = std::fs::read_to_string(&latest)
        .with_context(|| format!("{} has no checkpoint yet ({} is missing)", run_dir.display(), latest.display()))?;
    let named = checkpoints.join(name.trim());
    if is_complete_checkpoint(&named) {
        return Ok(named);
    }
    // First the checkpoint `latest` named, moved aside just before its same-step replacement was
    // renamed in; else the newest complete one.
    let aside = checkpoints.join(format!(".{}.old", name.trim()));
    let mut complete: Vec<PathBuf> = checkpoint_dirs(&checkpoints)?.into_iter().filter(|d| is_complete_checkpoint(d)).collect();
    complete.sort();
    let fallback = if is_complete_checkpoint(&aside) { Some(aside) } else { complete.pop() };
    match fallback {
        Some(dir) => {
            eprintln!("warning: {} names {}, which is missing or incomplete; using {}", latest.display(), named.display(), dir.display());
            Ok(dir)
        }
        None => anyhow::bail!("{} names {}, which does not exist, and no other checkpoint is complete", latest.display(), named.display()),
    }
}

/// What a [`UserMethod`]'s constructor is given: the agent it joins (sizes: `image_size`,
/// `frame_stack`, `channels_per_frame()`), the agent's Burn device and the run's seed.
pub struct MethodContext<'a> {
    /// The agent's config, its sizes derived from the run and the task.
    pub agent: &'a AgentConfig,
    /// The device the agent's tensors live on (`run.device`).
    pub device: &'a Device,
    /// `run.seed`.
    pub seed: u64,
}

type BuildMethod = dyn Fn(&MethodContext<'_>) -> anyhow::Result<Box<dyn Exploration>>;

/// An exploration method of the user's own (an [`Exploration`]), added to the agent beside the
/// ones its `agent.method` builds. The loop calls `build` once per process: for a new run, and
/// again on resume, where the checkpoint then restores the method's state (`load_state`).
pub struct UserMethod {
    name: String,
    build: Box<BuildMethod>,
}

/// Builds the user's methods for `config`'s agent, checking each against the name it was added
/// under (the name keys its metrics, its checkpoint state and `config.toml`'s `user_methods`).
fn build_methods(methods: &[UserMethod], config: &TrainConfig, device: &Device) -> Result<Vec<Box<dyn Exploration>>> {
    let context = MethodContext { agent: &config.agent, device, seed: config.run.seed };
    methods
        .iter()
        .map(|method| {
            let built = (method.build)(&context).with_context(|| format!("building user method `{}`", method.name))?;
            anyhow::ensure!(
                built.name() == method.name,
                "user method `{}` built an exploration method named `{}`; add it under the name its `Exploration::name` \
                 returns",
                method.name,
                built.name()
            );
            Ok(built)
        })
        .collect()
}

/// The training loop as a library: what `xtask train` runs, callable from a program that adds
/// exploration methods of its own. It writes the same run directory (config.toml, train.csv,
/// eval.csv, TensorBoard events, GIFs, positions, replay, checkpoints), so `xtask plot`, `report`,
/// `eval` and `train --resume`'s rules all apply.
///
/// ```no_run
/// # fn rnd(_: &xtask::MethodContext<'_>) -> anyhow::Result<Box<dyn cde_agents::Exploration>> { unimplemented!() }
/// use xtask::{Preset, TrainConfig, Trainer};
///
/// let config = TrainConfig::resolve(Preset::Quick, None, &["run.task=knob".into(), "agent.method=rgb".into()])?;
/// let summary = Trainer::new(config, "runs/rnd_knob").method("rnd", rnd).run()?;
/// println!("stopped at step {}", summary.global_step);
/// # Ok::<(), anyhow::Error>(())
/// ```
pub struct Trainer {
    config: TrainConfig,
    run_dir: PathBuf,
    resume: bool,
    methods: Vec<UserMethod>,
}

impl Trainer {
    /// A run of `config` in `run_dir`, as `xtask train --run-dir` starts it: a directory that
    /// already holds a run (a checkpoint or finished episodes) is resumed with its own
    /// `config.toml`, never overwritten.
    pub fn new(config: TrainConfig, run_dir: impl Into<PathBuf>) -> Trainer {
        Trainer { config, run_dir: run_dir.into(), resume: false, methods: Vec::new() }
    }

    /// Continues the run in `run_dir` with its own `config.toml`, as `xtask train --resume`
    /// does; `overrides` (`key=value`) may change only how long or where it runs
    /// (`run.num_train_frames`, `run.max_wall_s`, `run.device`, `run.checkpoint_every_frames`)
    /// and are recorded in `config.toml`.
    pub fn resume(run_dir: impl Into<PathBuf>, overrides: &[String]) -> Result<Trainer> {
        let run_dir = run_dir.into();
        let path = run_dir.join("config.toml");
        let config = TrainConfig::load_for_resume(&path, overrides)?;
        if !overrides.is_empty() {
            // Recorded, so the run directory says how it was run.
            write_atomic(&path, config.to_toml()?.as_bytes())?;
            println!("{}: {}", path.display(), overrides.join(" "));
        }
        Ok(Trainer { config, run_dir, resume: true, methods: Vec::new() })
    }

    /// Adds an exploration method built by `build` (once for a new run, once more on every
    /// resume), named `name`: its `Exploration::name`, which keys its metrics (`name/...` in
    /// train.csv), its checkpoint state and the run's label in plots (`rgb+name`).
    pub fn method(
        mut self,
        name: &str,
        build: impl Fn(&MethodContext<'_>) -> anyhow::Result<Box<dyn Exploration>> + 'static,
    ) -> Trainer {
        self.methods.push(UserMethod { name: name.to_owned(), build: Box::new(build) });
        self
    }

    /// Trains until `run.num_train_frames`, `run.max_wall_s` or Ctrl-C (which checkpoints first),
    /// logging and checkpointing as `xtask train` does.
    pub fn run(self) -> Result<Summary> {
        let Trainer { mut config, run_dir, mut resume, methods } = self;
        if !resume && holds_run(&run_dir) {
            println!("{} already holds a run; resuming it with its own config.toml", run_dir.display());
            config = TrainConfig::load(&run_dir.join("config.toml"))?;
            resume = true;
        }
        let names: Vec<String> = methods.iter().map(|m| m.name.clone()).collect();
        let config = if resume {
            // A resumed config is the run's own config.toml, so its list is the recorded one.
            let recorded = &config.user_methods;
            anyhow::ensure!(
                *recorded == names,
                "{} was trained with user methods {recorded:?} (config.toml `user_methods`) but this program adds \
                 {names:?}; resume it from a program that adds the same methods in the same order{}",
                run_dir.display(),
                if names.is_empty() { " (`xtask train` adds none: use the program that trained it)" } else { "" }
            );
            config
        } else {
            anyhow::ensure!(
                config.user_methods.is_empty() || config.user_methods == names,
                "config.user_methods is {:?} but this program adds {names:?}; leave the field empty (the trainer \
                 fills it)",
                config.user_methods
            );
            config.user_methods = names;
            config
        };
        train(config, &run_dir, resume, &methods)
    }
}

/// Env seed of training episode `episode` of a run seeded `run_seed`: distinct per run seed and
/// per episode. Replaying a stored episode resets the env with it.
pub fn episode_seed(run_seed: u64, episode: u64) -> u64 {
    run_seed.wrapping_mul(1_000_003).wrapping_add(episode)
}

/// Trains with `config` in `run_dir` (a new run: `config.toml` is written first) or resumes the
/// run there. Ctrl-C checkpoints and returns early.
fn train(config: TrainConfig, run_dir: &Path, resume: bool, methods: &[UserMethod]) -> Result<Summary> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    if !resume {
        // Checked before config.toml is written, so the run there keeps its own.
        anyhow::ensure!(
            !holds_run(run_dir),
            "{} already holds a run (a checkpoint or finished episodes); continue it with --resume, or pick another \
             --run-dir",
            run_dir.display()
        );
        write_atomic(&run_dir.join("config.toml"), config.to_toml()?.as_bytes())?;
    }
    println!("run directory: {}", run_dir.display());
    println!("{}", config.to_toml()?);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C while the checkpoint is written kills the process as usual.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\ninterrupted: writing a checkpoint, then exiting (Ctrl-C again to abort)");
        });
    }
    if let Some(warning) = gate_warning(&config) {
        eprintln!("{warning}");
    }
    if config.env.shaping == cde_envs::Shaping::Dense {
        eprintln!("note: env.shaping = dense: a shaped reward for checking the pipeline, not the paper's sparse setting");
    }
    let mut workspace = Workspace::new(config, run_dir, resume, methods)?;
    let summary = workspace.train(&stop)?;
    if summary.interrupted {
        let why = if summary.out_of_time { "the wall-clock budget (run.max_wall_s) is spent" } else { "interrupted" };
        let how = if methods.is_empty() {
            format!("`cargo xtask train --resume {}`", run_dir.display())
        } else {
            "the program that adds its user methods (`Trainer::new` or `Trainer::resume` on the same directory)".to_owned()
        };
        println!("{why}: stopped at step {}; resume with {how}", summary.global_step);
    }
    Ok(summary)
}

/// The exploration noise `xtask eval --noise` adds to the deterministic policy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EvalNoise {
    /// A fixed std (0: the deterministic policy).
    Std(f64),
    /// The std the run's `agent.stddev_schedule` gives at the checkpoint's step.
    Training,
}

impl std::str::FromStr for EvalNoise {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<EvalNoise> {
        if text == "train" {
            return Ok(EvalNoise::Training);
        }
        match text.parse::<f64>() {
            Ok(std) if std.is_finite() && std >= 0.0 => Ok(EvalNoise::Std(std)),
            _ => anyhow::bail!("--noise `{text}` is neither a std >= 0 (e.g. 0.3) nor `train` (the training std at the checkpoint's step)"),
        }
    }
}

/// What `xtask eval` measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalSummary {
    /// Fraction of episodes with a success after some step.
    pub success_rate: f64,
    /// Fraction of episodes whose last step was a success.
    pub success_at_end_rate: f64,
    /// The std of the noise added to the actions.
    pub noise_std: f64,
}

/// `xtask eval`: loads a checkpoint and evaluates it in deployment mode (no mask source unless
/// the method reads masks as input), with `noise` added to its actions, writing a GIF of the
/// first episode. Episode `i` of `--seed S` starts from env seed `2^40 + S * 1000003 + i`.
pub fn eval(checkpoint: &Path, episodes: u32, seed: u64, noise: EvalNoise, out: Option<&Path>) -> Result<EvalSummary> {
    let checkpoint = if checkpoint.join("agent").is_dir() { checkpoint.to_path_buf() } else { latest_checkpoint(checkpoint)? };
    let config = TrainConfig::load(&checkpoint.join("config.toml"))?;
    anyhow::ensure!(
        config.user_methods.is_empty(),
        "{} was trained with user methods {:?}, which only the program that adds them can build; evaluate it there \
         (its runs evaluate on schedule, see eval.csv)",
        checkpoint.display(),
        config.user_methods
    );
    let state: LoopState = serde_json::from_slice(&std::fs::read(checkpoint.join("state.json")).with_context(|| format!("reading {}/state.json", checkpoint.display()))?)
        .with_context(|| format!("{}/state.json is corrupt", checkpoint.display()))?;
    let noise_std = match noise {
        EvalNoise::Std(std) => std,
        EvalNoise::Training => cde_core::Schedule::parse(&config.agent.stddev_schedule)
            .map_err(|e| anyhow::anyhow!("agent.stddev_schedule of {}: {e}", checkpoint.display()))?
            .value(state.global_step),
    };
    let task = TaskSpec::get(&config.run.task)?;
    let device = burn_device(config.run.device)?;
    let mut agent = Agent::load(checkpoint.join("agent"), &device).with_context(|| format!("loading {}", checkpoint.display()))?;
    let mut env = cde_envs::make_env(task.id, &config.env, Some(renderer(config.run.image_size)?))?;
    let mut masks = cde_core::mask_source_from_spec(&config.run.mask_source.to_string(), task, seed)?;
    let (mut successes, mut at_end) = (0u32, 0u32);
    for index in 0..episodes {
        let episode_seed = EVAL_SEED_OFFSET + seed.wrapping_mul(1_000_003) + u64::from(index);
        let obs = env.reset(episode_seed)?;
        masks.reset(episode_seed)?;
        let noise = (noise_std > 0.0).then(|| (noise_std as f32, ChaCha8Rng::seed_from_u64(episode_seed)));
        let acting = Acting { step: state.global_step, record: index == 0 && out.is_some(), noise };
        let outcome = run_episode(&mut env, &mut agent, masks.as_mut(), obs, &config.run, acting)?;
        successes += u32::from(outcome.success);
        at_end += u32::from(outcome.success_at_end);
        println!(
            "episode {index}: reward {:.1}, length {}, success {}, success at the end {}",
            outcome.reward, outcome.length, outcome.success, outcome.success_at_end
        );
        if let (Some(out), false) = (out, outcome.frames.is_empty()) {
            let path = out.join("eval_episode_0.gif");
            video::write_gif(&path, &outcome.frames)?;
            println!("wrote {}", path.display());
        }
    }
    let rate = |count: u32| f64::from(count) / f64::from(episodes.max(1));
    let summary = EvalSummary { success_rate: rate(successes), success_at_end_rate: rate(at_end), noise_std };
    println!(
        "success rate {:.2} (at the end {:.2}) over {episodes} episodes at noise std {noise_std:.3}, agent step {} ({})",
        summary.success_rate,
        summary.success_at_end_rate,
        state.global_step,
        checkpoint.display()
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint as `Workspace::checkpoint` writes it, under `dir/.NAME.tmp`, marked `tag`.
    fn staged_checkpoint(dir: &Path, name: &str, tag: &str) -> PathBuf {
        let tmp = dir.join(format!(".{name}.tmp"));
        std::fs::create_dir_all(tmp.join("agent")).unwrap();
        std::fs::write(tmp.join("agent").join(cde_agents::MANIFEST_FILE), tag).unwrap();
        std::fs::write(tmp.join("state.json"), tag).unwrap();
        std::fs::write(tmp.join("config.toml"), tag).unwrap();
        tmp
    }

    fn tag_of(checkpoint: &Path) -> String {
        std::fs::read_to_string(checkpoint.join("state.json")).unwrap()
    }

    /// A crash between any two filesystem operations of a checkpoint write, a new step's or a
    /// rewrite of the same step's, leaves `latest_checkpoint` a complete checkpoint (the old one
    /// or the new one, never a missing directory), and the next write leaves the folder clean.
    #[test]
    fn a_crash_at_any_point_of_a_checkpoint_write_leaves_a_complete_checkpoint() {
        for (new_name, new_tag) in [("step_000000000200", "new step"), ("step_000000000100", "same step again")] {
            for crash_after in 0..8 {
                let run = tempfile::tempdir().unwrap();
                let dir = run.path().join(CHECKPOINT_DIR);
                std::fs::create_dir_all(&dir).unwrap();
                for (name, tag) in [("step_000000000050", "older"), ("step_000000000100", "previous")] {
                    install_checkpoint(&dir, name, &staged_checkpoint(&dir, name, tag), usize::MAX).unwrap();
                }
                assert_eq!(tag_of(&latest_checkpoint(run.path()).unwrap()), "previous");

                install_checkpoint(&dir, new_name, &staged_checkpoint(&dir, new_name, new_tag), crash_after).unwrap();
                let found = latest_checkpoint(run.path()).unwrap_or_else(|e| panic!("{new_tag}, crash after {crash_after} ops: {e}"));
                let tag = tag_of(&found);
                assert!(["previous", new_tag].contains(&tag.as_str()), "{new_tag}, crash after {crash_after}: found `{tag}`");

                // The next checkpoint (as a resumed run writes) installs cleanly over the debris.
                let name = "step_000000000300";
                install_checkpoint(&dir, name, &staged_checkpoint(&dir, name, "next"), usize::MAX).unwrap();
                assert_eq!(tag_of(&latest_checkpoint(run.path()).unwrap()), "next");
                let mut left: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
                left.sort();
                let stray: Vec<&String> = left.iter().filter(|n| n.starts_with('.')).collect();
                assert!(stray.is_empty(), "{new_tag}, crash after {crash_after}: {left:?}");
                assert_eq!(checkpoint_dirs(&dir).unwrap().len(), CHECKPOINTS_KEPT, "{left:?}");
            }
        }
    }

    /// An episode that succeeds and then fails (a door opened, then let fall shut) counts for
    /// success-once but not at the end; one that ends in success counts for both.
    #[test]
    fn success_at_end_differs_from_success_once() {
        let mut outcome = EpisodeOutcome::new();
        for (reward, success) in [(0.0, false), (1.0, true), (1.0, true), (0.0, false)] {
            outcome.observe(reward, success);
        }
        assert!(outcome.success && !outcome.success_at_end);
        assert_eq!((outcome.reward, outcome.length), (2.0, 4));
        outcome.observe(1.0, true);
        assert!(outcome.success && outcome.success_at_end);
        let mut never = EpisodeOutcome::new();
        never.observe(0.0, false);
        assert!(!never.success && !never.success_at_end);
    }

    #[test]
    fn eval_noise_parses_a_std_or_train() {
        assert_eq!("0.3".parse::<EvalNoise>().unwrap(), EvalNoise::Std(0.3));
        assert_eq!("train".parse::<EvalNoise>().unwrap(), EvalNoise::Training);
        for bad in ["-1", "nan", "loud"] {
            let err = bad.parse::<EvalNoise>().unwrap_err().to_string();
            assert!(err.contains("`train`") && err.contains(bad), "{err}");
        }
    }

    /// The action columns: the fraction of components at the bound and the mean |a|.
    #[test]
    fn episode_measures_count_saturated_action_components() {
        let mut measures = EpisodeMeasures::new();
        measures.observe_action(&[1.0, -1.0, 0.5, 0.0]);
        measures.observe_action(&[0.995, 0.2, -0.2, -0.9]);
        let columns: std::collections::HashMap<String, f64> = measures.columns().into_iter().collect();
        assert_eq!(columns["episode_action_saturated_fraction"], 3.0 / 8.0);
        let mean = (1.0 + 1.0 + 0.5 + 0.995 + 0.2 + 0.2 + 0.9) / 8.0;
        assert!((columns["episode_mean_abs_action"] - mean).abs() < 1e-6);
    }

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
        let err = train(config, dir.path(), false, &[]).unwrap_err().to_string();
        assert!(err.contains("already holds a run") && err.contains("--resume"), "{err}");
        assert_eq!(std::fs::read_to_string(dir.path().join("config.toml")).unwrap(), "the run's own");
    }
}
