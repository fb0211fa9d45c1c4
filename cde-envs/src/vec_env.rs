//! `BatchEnv`: N envs of one task, physics stepped in parallel on rayon, frames drawn in one
//! `render_batch` call.

use std::sync::Arc;

use cde_core::{Action, Env, Observation, Step, VecEnv};
use cde_render::Renderer;
use rayon::prelude::*;

use crate::config::EnvConfig;
use crate::env::{TaskEnv, render_context};
use crate::error::Error;
use crate::policy::PrivilegedState;
use crate::reward::ExplorationMeasures;
use crate::tasks::task;

/// N envs of one task behind `cde_core::VecEnv`. They share one renderer and one set of meshes;
/// their physics runs on the rayon pool, one env per task, so a batch scales with the cores.
pub struct BatchEnv {
    envs: Vec<TaskEnv>,
}

/// Builds `num_envs` envs of a task sharing `renderer` (required when `cfg.render`).
pub fn make_vec_env(
    task_id: &str,
    cfg: &EnvConfig,
    num_envs: usize,
    renderer: Option<Arc<Renderer>>,
) -> cde_core::Result<BatchEnv> {
    if num_envs == 0 {
        return Err(Error::EmptyBatch.into());
    }
    let task_impl = task(task_id, cfg.knob)?;
    let resolved = cfg.resolve(&task_impl.defaults())?;
    let template = task_impl.build(&resolved);
    let render = render_context(&resolved, renderer, &template)?;
    if let Some(ctx) = &render
        && (ctx.renderer.max_batch() as usize) < num_envs
    {
        return Err(Error::Config {
                field: "num_envs",
                message: format!(
                    "{num_envs} envs do not fit one render batch of this renderer (max_batch {}); build it with max_batch >= {num_envs}",
                    ctx.renderer.max_batch()
                ),
            }
            .into());
    }
    let mut envs = Vec::with_capacity(num_envs);
    for _ in 0..num_envs {
        let task_impl = task(task_id, cfg.knob)?;
        envs.push(TaskEnv::from_parts(
            task_impl,
            resolved.clone(),
            template.clone(),
            render.clone(),
        ));
    }
    Ok(BatchEnv { envs })
}

impl BatchEnv {
    /// Ground truth of env `index`.
    pub fn privileged(&self, index: usize) -> cde_core::Result<PrivilegedState> {
        Ok(self.env(index)?.privileged())
    }

    /// The exploration measures of env `index` after its last reset or step
    /// ([`TaskEnv::measures`]).
    pub fn measures(&self, index: usize) -> cde_core::Result<ExplorationMeasures> {
        Ok(self.env(index)?.measures())
    }

    /// Env `index` (read-only).
    pub fn env(&self, index: usize) -> cde_core::Result<&TaskEnv> {
        let num_envs = self.envs.len();
        self.envs
            .get(index)
            .ok_or_else(|| Error::EnvIndex { index, num_envs }.into())
    }

    /// Draws every env's current frame in one batch and builds the observations of `indices`.
    fn observe(&self, indices: &[usize]) -> cde_core::Result<Vec<Observation>> {
        let ctx = self.envs[0].render_context();
        let frames = match ctx {
            Some(ctx) => {
                let drawn: Vec<usize> = indices
                    .iter()
                    .copied()
                    .filter(|&i| !self.envs[i].is_blown_up())
                    .collect();
                let scenes: Vec<_> = drawn
                    .iter()
                    .map(|&i| self.envs[i].scene().expect("rendering envs have scenes"))
                    .collect();
                let mut frames = ctx
                    .renderer
                    .render_batch(&scenes)
                    .map_err(Error::from)?
                    .into_iter();
                indices
                    .iter()
                    .map(|i| {
                        if drawn.contains(i) {
                            frames.next()
                        } else {
                            None
                        }
                    })
                    .collect::<Vec<_>>()
            }
            None => vec![None; indices.len()],
        };
        Ok(indices
            .iter()
            .zip(frames)
            .map(|(&i, frame)| self.envs[i].observation(frame))
            .collect())
    }

    fn check_len(&self, what: &'static str, got: usize) -> cde_core::Result<()> {
        if got != self.envs.len() {
            return Err(Error::BatchSize {
                what,
                expected: self.envs.len(),
                got,
            }
            .into());
        }
        Ok(())
    }
}

impl VecEnv for BatchEnv {
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn action_dim(&self) -> usize {
        self.envs[0].action_dim()
    }

    fn concepts(&self) -> &[String] {
        self.envs[0].concepts()
    }

    fn reset(&mut self, seeds: &[u64]) -> cde_core::Result<Vec<Observation>> {
        self.check_len("seeds", seeds.len())?;
        self.envs
            .par_iter_mut()
            .zip(seeds)
            .for_each(|(env, &seed)| env.reset_state(seed));
        let all: Vec<usize> = (0..self.envs.len()).collect();
        self.observe(&all)
    }

    fn reset_one(&mut self, index: usize, seed: u64) -> cde_core::Result<Observation> {
        let num_envs = self.envs.len();
        let env = self
            .envs
            .get_mut(index)
            .ok_or(Error::EnvIndex { index, num_envs })?;
        env.reset(seed)
    }

    fn step(&mut self, actions: &[Action]) -> cde_core::Result<Vec<Step>> {
        self.check_len("actions", actions.len())?;
        for action in actions {
            action.validate(self.envs[0].action_dim())?;
        }
        let outcomes: Vec<_> = self
            .envs
            .par_iter_mut()
            .zip(actions)
            .map(|(env, action)| env.advance(action))
            .collect();
        let outcomes = outcomes.into_iter().collect::<cde_core::Result<Vec<_>>>()?;
        let all: Vec<usize> = (0..self.envs.len()).collect();
        let observations = self.observe(&all)?;
        Ok(outcomes
            .into_iter()
            .zip(observations)
            .map(|(o, obs)| Step {
                obs,
                reward: o.reward,
                terminated: o.terminated,
                truncated: o.truncated,
                info: o.info,
            })
            .collect())
    }
}
