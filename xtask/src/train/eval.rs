//! Evaluation: the loop's on schedule ([`Workspace::evaluate`], logged to eval.csv and
//! TensorBoard) and `xtask eval`'s of a checkpoint ([`eval`]), both through [`run_episode`].

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use cde_agents::{Agent, burn_device};
use cde_core::{Action, Env, MaskSource, Observation, TaskSpec, step_repeated};
use cde_envs::TaskEnv;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::observation::{StackedObservation, clean_counts};
use super::{LoopState, Workspace, latest_checkpoint, renderer};
use crate::config::TrainConfig;
use crate::video;

/// Env seeds of `xtask eval`'s episodes are offset so they never coincide with training seeds
/// (the loop's evaluations draw theirs from [`cde_core::EvalEpisodes::episode_seed`]).
pub(super) const EVAL_SEED_OFFSET: u64 = 1 << 40;

impl Workspace {
    /// Deterministic evaluation episodes (`num_eval_episodes`, or `final_eval_episodes` for the
    /// end-of-run one), their starts drawn as `run.eval_episodes_from` says; CDE acts from its own
    /// predicted gate (deployment mode), RGBM is given masks as in training. The first episode
    /// becomes a GIF. Logs success-once and success-at-end rates to eval.csv and TensorBoard.
    pub(super) fn evaluate(&mut self, kind: Evaluation) -> Result<()> {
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

}


/// Which evaluation [`Workspace::evaluate`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Evaluation {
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
}
