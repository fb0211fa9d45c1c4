//! Recorded rollouts for mask analysis: wrist-camera frames with their ground-truth concept masks,
//! from each task's scripted solver and from random actions.
//!
//! The scripted episodes use the noise-free reference policy, so the task object is approached as
//! a trained policy would approach it; the random-action episodes wander, so frames with the object
//! partly or wholly out of view are represented too. `cde_core::iou_report_redrawn` measures a
//! mask source on them (`cargo xtask iou`, which streams them through [`rollouts_with`]), and
//! `cde_core::calibrate_vlm_severity` fits the VLM-like presets to them by the same protocol
//! (`cargo xtask iou --calibrate`).

use std::sync::Arc;

use cde_core::{Action, Env, LabelledFrame, RecordedEpisode, TaskSpec};
use cde_render::{Renderer, RendererBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::EnvConfig;
use crate::env::{TaskEnv, make_env};
use crate::error::Error;
use crate::policy::ScriptedPolicy;

/// Records `episodes` scripted and then `episodes` random-action rollouts of task `task_id`, up
/// to `steps` steps each (an episode that ends sooner stops there), in the default [`EnvConfig`]
/// with a renderer of its camera size built for the call (lavapipe when there is no GPU).
///
/// Each episode holds the reset frame and one frame per step, and carries its env reset seed,
/// `seed * 7919 + index` (index 0.. over scripted then random episodes), which
/// [`cde_core::iou_report`] hands to the mask source's `reset`. The random actions are uniform
/// in `[-1, 1]` per component, drawn from one generator seeded with `seed`. The same arguments
/// give the same episodes.
///
/// Use [`record_rollouts_with`] to share one renderer between several calls.
///
/// # Errors
///
/// An unknown task id, no graphics adapter, or a failure inside the env or renderer.
pub fn record_rollouts(task_id: &str, episodes: u32, steps: u32, seed: u64) -> cde_core::Result<Vec<RecordedEpisode>> {
    let camera = EnvConfig::default().camera;
    let renderer = RendererBuilder::new().size(camera.width, camera.height).build().map_err(Error::from)?;
    record_rollouts_with(Arc::new(renderer), task_id, episodes, steps, seed)
}

/// [`record_rollouts`] with a given renderer, whose frame size must be the default camera's
/// (84 x 84).
///
/// # Errors
///
/// As [`record_rollouts`], and a renderer of another frame size.
pub fn record_rollouts_with(
    renderer: Arc<Renderer>,
    task_id: &str,
    episodes: u32,
    steps: u32,
    seed: u64,
) -> cde_core::Result<Vec<RecordedEpisode>> {
    rollouts_with(renderer, task_id, episodes, steps, seed)?.collect()
}

/// The episodes of [`record_rollouts_with`], recorded one at a time as the iterator is advanced,
/// so a long measurement (`cargo xtask iou`) holds one episode's frames at a time.
///
/// # Errors
///
/// An unknown task id or a renderer of another frame size here; a failure inside the env or
/// renderer from the iterator (after which it yields nothing more).
pub fn rollouts_with(
    renderer: Arc<Renderer>,
    task_id: &str,
    episodes: u32,
    steps: u32,
    seed: u64,
) -> cde_core::Result<Rollouts> {
    let task = TaskSpec::get(task_id)?;
    let env = make_env(task.id, &EnvConfig::default(), Some(renderer))?;
    let policy = env.scripted_policy();
    Ok(Rollouts {
        env,
        policy,
        rng: ChaCha8Rng::seed_from_u64(seed),
        action_dim: task.action_dim,
        episodes,
        steps,
        seed,
        index: 0,
    })
}

/// The iterator of [`rollouts_with`]: `episodes` scripted, then `episodes` random-action episodes.
pub struct Rollouts {
    env: TaskEnv,
    policy: Box<dyn ScriptedPolicy>,
    rng: ChaCha8Rng,
    action_dim: usize,
    episodes: u32,
    steps: u32,
    seed: u64,
    index: u32,
}

impl Rollouts {
    fn record(&mut self, scripted: bool, episode_seed: u64) -> cde_core::Result<RecordedEpisode> {
        let obs = self.env.reset(episode_seed)?;
        self.policy.reset();
        let mut frames = Vec::with_capacity(self.steps as usize + 1);
        frames.push(LabelledFrame::from(&obs));
        for _ in 0..self.steps {
            let action = if scripted {
                self.policy.act(&self.env.privileged())?
            } else {
                Action::new((0..self.action_dim).map(|_| self.rng.random_range(-1.0f32..1.0)).collect())
            };
            let step = self.env.step(&action)?;
            frames.push(LabelledFrame::from(&step.obs));
            if step.done() {
                break;
            }
        }
        Ok(RecordedEpisode { seed: episode_seed, frames })
    }
}

impl Iterator for Rollouts {
    type Item = cde_core::Result<RecordedEpisode>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.index >= 2 * self.episodes {
            return None;
        }
        let index = self.index;
        let scripted = index < self.episodes;
        let episode_seed = self.seed.wrapping_mul(7919).wrapping_add(u64::from(index));
        let episode = self.record(scripted, episode_seed);
        // After a failure the env's state is unknown: stop there.
        self.index = if episode.is_ok() { index + 1 } else { 2 * self.episodes };
        Some(episode)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = (2 * self.episodes - self.index) as usize;
        (0, Some(left))
    }
}
